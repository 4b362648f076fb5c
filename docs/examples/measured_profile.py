"""A synthetic "measured" runway profile, as a survey would write it, for ``mcsim profile-import``.

It is not a measurement: it is one trace that ``mcsim profiles`` sampled from taxi-60's PSD, plus
the case's mean profile (the runway height ``h_mean + h``), written as a profiler's CSV: distance
in metres with 4 decimals, elevation in millimetres with 3, units in the header.

    mcsim profiles taxi-60 --count 1 --seed 3 -o one.h5 --csv one/
    python docs/examples/measured_profile.py one/trace_00000.csv runway.csv
    mcsim profile-import runway.csv -o runway.h5 --plot runway.png
"""

from __future__ import annotations

import sys

import numpy as np


def convert(trace_csv: str, out_csv: str) -> None:
    with open(trace_csv) as fh:
        rows = [line for line in fh if not line.startswith("#")][1:]  # the comments, then the header
    data = np.loadtxt(rows, delimiter=",")
    x, h, h_mean = data.T
    with open(out_csv, "w") as fh:
        fh.write("# synthetic profile: made by mcsim profiles from taxi-60's PSD (not a measurement)\n")
        fh.write("distance (m),elevation (mm)\n")
        for a, b in zip(x, 1e3 * (h + h_mean)):
            fh.write(f"{a:.4f},{b:.3f}\n")


if __name__ == "__main__":
    convert(sys.argv[1], sys.argv[2])
    print(f"wrote {sys.argv[2]}")
