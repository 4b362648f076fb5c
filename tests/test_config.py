"""Cases: built-ins, TOML layering, round trip, and refusal of bad input (conventions §5)."""

import math

import pytest

from mcsim import CaseError, builtin_case_names, case_to_toml, load_case


def test_nine_builtin_cases_from_the_paper_and_three_on_the_oleo_gear():
    names = builtin_case_names()
    assert names[9:] == ["taxi-60-oleo", "takeoff-2.0-oleo", "landing-1.2-oleo"]
    for oleo in names[9:]:  # the paper's case but for its gear
        paper = load_case(oleo[: -len("-oleo")])
        case = load_case(oleo)
        assert case.gear.model == "oleo" and paper.gear.model == "linear"
        assert case.motion == paper.motion and case.initial == paper.initial and case.duration == paper.duration
    assert names[:9] == [
        "taxi-40",
        "taxi-60",
        "taxi-80",
        "takeoff-1.6",
        "takeoff-1.8",
        "takeoff-2.0",
        "landing-0.6",
        "landing-0.9",
        "landing-1.2",
    ]
    taxi = load_case("taxi-80")
    assert taxi.motion.speed == pytest.approx(80 / 3.6) and taxi.duration == 20.0
    assert taxi.runway.coupling == "moving" and taxi.wing_left.n_modes == 3 and taxi.runway.n_modes == 3
    to = load_case("takeoff-1.8")
    assert to.forward_speed(to.duration) == pytest.approx(216 / 3.6)
    assert to.motion.speed == 0.0
    ld = load_case("landing-1.2")
    assert ld.forward_speed(ld.duration) == pytest.approx(0.0, abs=1e-12)
    assert ld.initial.state == "touchdown" and ld.initial.sink_velocity == 1.2
    assert ld.motion.speed == pytest.approx(215 / 3.6)
    # the paper's PSD: variance A_r sqrt(pi / k_r) = 2.830e-5 m^2 (conventions §4)
    assert taxi.profile.psd.variance == pytest.approx(2.830e-5, rel=1e-3)
    # stores 0.2 rho_w A_w(0) L_w at 0.46 and 0.72 of the span
    assert [s.position for s in taxi.wing_left.stores] == [0.46, 0.72]
    assert taxi.wing_left.stores[0].mass == pytest.approx(0.2 * 42.7 * 10.0)
    # x_ref defaults to the contact position at mid-run
    assert taxi.resolved_x_ref == pytest.approx(100 + 80 / 3.6 * 10)


@pytest.mark.parametrize("name", builtin_case_names())
def test_round_trip_through_toml(tmp_path, name):
    case = load_case(name)
    path = tmp_path / "case.toml"
    path.write_text(case_to_toml(case))
    again = load_case(path)
    # the same dataclasses field by field; the file resolves x_ref (to the same point) and names the case
    assert again.resolved_x_ref == case.resolved_x_ref
    import dataclasses

    unresolved = dataclasses.replace(again.runway, x_ref=case.runway.x_ref)
    assert dataclasses.replace(again, name=case.name, runway=unresolved) == case


def test_layering_wing_sides_and_overrides(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text("""
base = "taxi-40"
duration = 5.0
[aircraft]
sprung_mass = 1.2e5
[wing]
n_modes = 4
damping_rate = 0.2
[wing.right]
stores = [{ position = 0.5, mass = 120.0 }]
n_modes = 2
[runway]
coupling = "frozen"
x_ref = 500.0
""")
    case = load_case(path)
    assert case.name == "mine" and case.base == "taxi-40"
    assert case.aircraft.sprung_mass == 1.2e5 and case.aircraft.unsprung_mass == 2.22e3
    assert case.wing_left.n_modes == 4 and case.wing_right.n_modes == 2
    assert case.wing_left.damping_rate == case.wing_right.damping_rate == 0.2
    assert len(case.wing_left.stores) == 2 and len(case.wing_right.stores) == 1
    assert case.runway.x_ref == 500.0 and case.resolved_x_ref == 500.0
    over = load_case(path, {"wing": {"n_modes": 1}})
    assert over.wing_left.n_modes == over.wing_right.n_modes == 1
    assert len(over.wing_right.stores) == 1


BAD = [
    ({"aircraft": {"sprung_mass": -1.0}}, "aircraft.sprung_mass", "in [1, 1e+07] (kg)"),
    ({"aircraft": {"tyre_stiffness": 0.0}}, "aircraft.tyre_stiffness", "in [1, 1e+11] (N/m)"),
    ({"aircraft": {"strut_damping": -5.0}}, "aircraft.strut_damping", "in [0, 1e+10]"),
    ({"wing": {"semi_span": 0.0}}, "wing.left.semi_span", "in [0.1, 500]"),
    ({"wing": {"n_modes": -1}}, "wing.left.n_modes", "integer in [0, 40]"),
    ({"wing": {"n_modes": 2.5}}, "wing.left.n_modes", "integer in [0, 40]"),
    ({"runway": {"n_modes": -3}}, "runway.n_modes", "integer in [0, 20000]"),
    ({"runway": {"length": -1.0}}, "runway.length", "in [1, 100000]"),
    ({"wing": {"damping_rate": -0.1}}, "wing.left.damping_rate", "in [0, 10000]"),
    ({"wing": {"right": {"stores": [{"position": 1.2, "mass": 10.0}]}}}, "wing.right.stores[0].position", "[0, 1]"),
    ({"wing": {"stores": [{"position": 0.5, "mass": -10.0}]}}, "wing.left.stores[0].mass", "in [0.001, 1e+06]"),
    ({"wing": {"mass_poly": [1.0, -2.0]}}, "wing.left.mass_poly", "> 0 on the whole span"),
    ({"aircraft": {"sprung_mass": math.nan}}, "aircraft.sprung_mass", "finite"),
    ({"aircraft": {"sprung_mass": 1e300}}, "aircraft.sprung_mass", "in [1, 1e+07]"),
    ({"aircraft": {"gravity": 1e308}}, "aircraft.gravity", "in [0.1, 100]"),
    ({"profile": {"psd": {"kind": "iso8608", "waviness": 500.0}}}, "profile.psd.waviness", "in [0.1, 10]"),
    ({"runway": {"n_modes": 10**8}}, "runway.n_modes", "integer in [0, 20000]"),
    ({"wing": {"fe_elements": 10**8}}, "wing.left.fe_elements", "integer in [8, 2000]"),
    ({"dt": 1e-300}, "dt", "steps per realisation"),
    ({"profile": {"mean": {"polynomial": [0.0, 1.0]}}}, "profile.mean", "within +-100 m"),
    ({"runway": {"bending_stiffness": math.inf}}, "runway.bending_stiffness", "finite"),
    ({"aircraft": {"sprung_mas": 1.0}}, "aircraft.sprung_mas", "accepted keys"),
    ({"wheels": {"n": 1}}, "wheels", "accepted top-level"),
    ({"runway": {"coupling": "sliding"}}, "runway.coupling", '"moving", "frozen"'),
    ({"profile": {"psd": {"k_r": -0.1}}}, "profile.psd.k_r", "in [1e-06, 1e+08]"),
    ({"profile": {"psd": {"kind": "fractal"}}}, "profile.psd.kind", '"gaussian"'),
    ({"profile": {"mean": {"wavelength": 0.0}}}, "profile.mean.wavelength", "amplitude != 0"),
    ({"duration": 200.0}, "duration", "leave the runway"),
    ({"dt": 30.0}, "dt", "(0, duration"),
    ({"motion": {"a0": 1500.0}}, "motion.a0", "runway.length"),
    ({"aero": {"lift": 1}}, "aero.lift", "true or false"),
    ({"runway": {"x_ref": 2000.0}}, "runway.x_ref", "runway.length"),
]


@pytest.mark.parametrize("override, key, accepted", BAD)
def test_bad_values_name_key_and_range(override, key, accepted):
    with pytest.raises(CaseError) as err:
        load_case("taxi-60", override)
    msg = str(err.value)
    assert "\n" not in msg
    assert key in msg and accepted in msg


def test_landing_cannot_run_past_the_stop():
    with pytest.raises(CaseError, match="stops at t = 39.8"):
        load_case("landing-0.6", {"duration": 45.0})


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("base = 'taxi-60'\n[aircraft\nsprung_mass = 1", "not valid TOML"),
        ("base = 'concorde'", "accepted a built-in case name"),
        ("duration = 3.0", "'base' is missing"),
        ("base = 'taxi-60'\naircraft = 3", "must be a table"),
        ("base = 'taxi-60'\n[aircraft]\nsprung_mass = nan", "finite"),
        ("base = 'taxi-60'\n[aircraft]\nsprung_mass = '1e5'", "aircraft.sprung_mass"),
    ],
)
def test_bad_files(tmp_path, text, fragment):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(CaseError, match=None) as err:
        load_case(path)
    assert fragment in str(err.value) and "\n" not in str(err.value)


def test_missing_file_and_unknown_name(tmp_path):
    with pytest.raises(CaseError, match="does not exist"):
        load_case(tmp_path / "nothing.toml")
    with pytest.raises(CaseError, match="neither a built-in case"):
        load_case("taxi-70")
