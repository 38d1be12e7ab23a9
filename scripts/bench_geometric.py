"""Benchmark: seconds for the complete workspace by the paper's geometric method.

At the default steps (dz 5 mm, dalpha 0.1 deg, 0.5 mm along the arcs), for
the four tool lengths of the paper's Fig. 17 (and with l_u = 0).

    python scripts/bench_geometric.py
"""

from __future__ import annotations

import time

from verne_mb.geometric import method as geometric
from verne_mb.model import params


def main():
    """Time the scan and print the seconds and volumes (m^3) per tool length (mm)."""
    p = params.load()
    for tools in ((50.0, 100.0, 150.0, 200.0), (0.0, 50.0, 100.0, 150.0, 200.0)):
        t0 = time.perf_counter()
        gm = geometric.GeometricModel(p)
        ws = geometric.scan(gm, tools)
        dt = time.perf_counter() - t0
        vols = ", ".join(f"{t:g}: P {ws.volume[(t, 'P')]:.5f} U {ws.volume[(t, 'U')]:.5f}" for t in tools)
        print(f"tools {tools}: {dt:.2f} s  ({len(ws.alpha)} alphas x {len(ws.z)} heights)\n  m3 {vols}")
    print("\ntarget: 10 s or less for the four tool lengths")


if __name__ == "__main__":
    main()
