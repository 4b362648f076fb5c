"""One rule for which analytical method applies: the reasons, and every consumer asks it."""

import pytest

from mcsim import MCSimError, load_case
from mcsim.analytic import analytic_statistics
from mcsim.case.applicability import applicability, applicable_methods

FROZEN = {"runway": {"coupling": "frozen"}}


@pytest.mark.parametrize(
    "base, over, expected, why",
    [
        ("taxi-60", FROZEN, ["exact", "published", "pem"], None),
        ("taxi-60", {}, ["pem"], "coupling"),
        ("taxi-60", {**FROZEN, "profile": {"psd": {"kind": "iso8608"}}}, ["pem"], "Gaussian"),
        (
            "taxi-60",
            {**FROZEN, "profile": {"modulation": {"shape": "patch", "factor": 2.0, "start": 200.0, "end": 210.0}}},
            ["pem"],
            "modulated",
        ),
        (
            "taxi-60",
            {**FROZEN, "profile": {"modulation": {"shape": "patch", "factor": 1.0, "start": 200.0, "end": 210.0}}},
            ["exact", "published", "pem"],
            None,
        ),
        ("takeoff-2.0", FROZEN, ["pem"], "stands still"),  # V = 0 at t = 0
        ("takeoff-2.0", {**FROZEN, "motion": {"speed_kmh": 30.0}, "duration": 5.0}, ["published", "pem"], "accelerates"),
        ("taxi-60", {**FROZEN, "motion": {"speed_kmh": 0.0}}, ["pem"], "stands still"),
    ],
)
def test_methods_and_reasons(base, over, expected, why):
    case = load_case(base, over)
    assert applicable_methods(case) == expected
    refused = [m for m in ("exact", "published") if m not in expected]
    for m in refused:
        reason = applicability(case, m)
        assert why in reason or "accelerates" in reason
        # the closed forms refuse with exactly the rule's reason, before any work
        with pytest.raises(MCSimError) as err:
            analytic_statistics(case, m, channels=["z1.disp"])
        assert str(err.value) == reason
    assert applicability(case, "pem") is None


def test_unknown_method_is_refused():
    with pytest.raises(ValueError, match="accepted one of exact, published, pem"):
        applicability(load_case("taxi-60"), "bogus")
