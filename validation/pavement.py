"""What runway a PSD describes, by the pavement engineers' measures (docs/profiles.md).

For the built-in cases' roughness (every built-in case has the paper's Gaussian PSD) and for the
ISO 8608 classes A-E (waviness 2, band 0.011-2.83 cycles/m): the distribution of the whole-trace
IRI and of the largest gap under a 3 m straightedge over sampled traces of the built-in runway
(1400 m), and the mean IRI the Gaussian closed form gives (:func:`mcsim.roughness.indices.expected_iri`).

    python -m mcsim.validation.pavement          # the tables of docs/profiles.md (about 1 min)
"""

from __future__ import annotations

import numpy as np

from mcsim.case.config import load_case
from mcsim.roughness.indices import STRAIGHTEDGE_CRITERION, expected_iri, iri, straightedge
from mcsim.roughness.profiles import case_sampler

__all__ = ["pavement_study", "pavement_report"]

CLASSES = "ABCDE"


def _indices(case, count: int, seed: int) -> dict:
    sampler = case_sampler(case)
    values, gaps = [], []
    for start in range(0, count, 100):  # the random part only: what the PSD describes
        h, _ = sampler.sample(range(start, min(count, start + 100)), seed)
        values.append(iri(sampler.x, h).whole)
        gaps.append(straightedge(sampler.x, h)[0])
    v, g = np.concatenate(values), np.concatenate(gaps)
    return {
        "count": count,
        "length": float(sampler.x[-1] - sampler.x[0]),
        "dx": float(sampler.dx),
        "iri_median": float(np.median(v)),
        "iri_5": float(np.percentile(v, 5)),
        "iri_95": float(np.percentile(v, 95)),
        "iri_mean": float(v.mean()),
        "iri_mean_se": float(v.std(ddof=1) / np.sqrt(v.size)),
        "iri_expected": expected_iri(sampler.psd, sampler.dx),
        "gap_median": float(np.median(g)),
        "gap_95": float(np.percentile(g, 95)),
        "over_criterion": float(np.mean(g > STRAIGHTEDGE_CRITERION)),
    }


def pavement_study(count: int = 1000, class_count: int = 200, seed: int = 1) -> list[dict]:
    rows = [{"psd": "the paper's Gaussian (every built-in case)", **_indices(load_case("taxi-60"), count, seed)}]
    for c in CLASSES:
        case = load_case("taxi-60", {"profile": {"psd": {"kind": "iso8608", "road_class": c}}})
        rows.append({"psd": f"ISO 8608 class {c}", **_indices(case, class_count, seed)})
    return rows


def pavement_report(count: int = 1000, class_count: int = 200) -> str:
    rows = pavement_study(count, class_count)
    lines = [
        "| roughness | traces | IRI median (5-95 %), m/km | mean IRI sampled / closed form, m/km | "
        "3 m straightedge gap median (95 %), mm | traces over 3 mm |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['psd']} | {r['count']} of {r['length']:.0f} m | {r['iri_median']:.3g} ({r['iri_5']:.3g}-{r['iri_95']:.3g}) | "
            f"{r['iri_mean']:.3f} ± {r['iri_mean_se']:.3f} / {r['iri_expected']:.3f} | "
            f"{1e3 * r['gap_median']:.3g} ({1e3 * r['gap_95']:.3g}) | {100 * r['over_criterion']:.0f} % |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    print(pavement_report())
