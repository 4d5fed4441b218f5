"""README figure: max continuous apex vs rail friction, ours (a sweep) next to the thesis's.

hopper sweep tools/sweeps/friction_mass.toml --out runs/friction_mass.parquet
python tools/figure_friction.py runs/friction_mass.parquet docs/figures/friction_vs_thesis.png
"""

from __future__ import annotations

import sys

import pyarrow.parquet as pq

from hopper_rt.core.plots import plt

THESIS = {0.0: 2.8 * 0.9, 1.5: 1.5 * 0.9, 2.28: 1.15}  # h_bar * leg length, and 1.15 m


def main(results: str, out: str) -> None:
    """Plot the sweep's apex over rail friction next to the thesis's figures, to ``out`` (PNG)."""
    rows = pq.read_table(results).to_pylist()
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for mass in sorted({r["param.added_mass"] for r in rows}):
        pts = sorted((r["param.rail_friction"], r["max_apex"]) for r in rows
                     if r["param.added_mass"] == mass)
        ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-",
                label=f"hopper_rt, {mass:.0f} kg added (torque limits)")
    ax.plot(list(THESIS), list(THESIS.values()), "ks--",
            label="thesis (Fig. 5.7, exp. 6.1.4), 0 kg")
    ax.axhline(0.9, color="grey", lw=0.8, ls=":")
    ax.text(2.9, 0.93, "standing hip height", ha="right", fontsize=8, color="grey")
    ax.set_xlabel("rail viscous friction [N s/m]")
    ax.set_ylabel("max continuous apex [m]")
    ax.set_ylim(0.8, 2.7)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Maximum continuous jumping height vs rail friction")
    fig.tight_layout()
    fig.savefig(out, dpi=110)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
