"""The self-contained HTML report of compare / diagnose / rail-friction (PNG plots inline)."""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path
from typing import Any

import numpy as np
from hopper_rt.calib.residual import EQUATIONS, Equations

from hopper_rt.core.effects import make_effect
from hopper_rt.core.plots import PHASE_COLORS, plt

__all__ = ["write_report", "write_figures", "residual_figures", "before_after_figure",
           "floor_figure"]

_PHASE_CODES = {"flight": 2, "touchdown": 3, "liftoff": 4, "stance": 3, "hanging": 0}


def _png(fig: Any) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


_MAX_POINTS = 6000
"""Points drawn per panel (every row still counts in the binned means and the heat maps)."""


def _thin(n: int) -> int:
    return max(1, n // _MAX_POINTS)


def _scatter(eq: Equations, r: np.ndarray, x_of: Any, xlabel: str, title: str) -> str:
    names = [n for n in EQUATIONS if np.any(eq.name == n)]
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.2), squeeze=False)
    for ax, nm in zip(axes[0], names, strict=True):
        m = eq.name == nm
        x = x_of(nm, m)
        k = _thin(int(m.sum()))
        ax.plot(x[::k], r[m][::k], ".", ms=1.5, alpha=0.4, color="tab:blue")
        # binned mean: the shape a missing effect leaves
        if np.ptp(x) > 0:
            bins = np.linspace(np.quantile(x, 0.01), np.quantile(x, 0.99), 25)
            idx = np.digitize(x, bins)
            cx = [x[idx == k].mean() for k in range(1, len(bins)) if np.sum(idx == k) > 5]
            cy = [r[m][idx == k].mean() for k in range(1, len(bins)) if np.sum(idx == k) > 5]
            ax.plot(cx, cy, "-", color="tab:red", lw=2, label="binned mean")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_xlabel(xlabel)
        ax.set_title(nm)
    axes[0][0].set_ylabel("residual [N m]")
    fig.suptitle(title)
    fig.tight_layout()
    return _png(fig)


def residual_figures(eq: Equations, r: np.ndarray, model: Any,
                     only: tuple[str, ...] | None = None) -> dict[str, str]:
    """Return the diagnostic plots of a residual (name -> base64 PNG).

    ``only``: the names to draw (``time``, ``velocity``, ``acceleration``, ``position``,
    ``torque``, ``lag``, ``heatmap``; default all).
    """
    s = eq.samples
    figs: dict[str, str] = {}
    want = set(only) if only is not None else None

    def wanted(name: str) -> bool:
        return want is None or name in want
    # 1. residual over time, phases shaded
    names = [n for n in EQUATIONS if np.any(eq.name == n)]
    if wanted("time"):
        fig, axes = plt.subplots(len(names), 1, figsize=(11, 2.2 * len(names)), squeeze=False)
        for ax, nm in zip(axes[:, 0], names, strict=True):
            m = eq.name == nm
            for ph, color in (("flight", PHASE_COLORS[2]), ("touchdown", PHASE_COLORS[3]),
                              ("liftoff", PHASE_COLORS[4])):
                pm = m & (eq.phase == ph)
                if pm.any():
                    ax.plot(eq.t[pm], np.zeros(pm.sum()), "|", color=color, ms=20, alpha=0.6)
            k = _thin(int(m.sum()))
            ax.plot(eq.t[m][::k], r[m][::k], ".", ms=1.5, color="tab:blue")
            ax.set_ylabel(f"{nm} [N m]")
        axes[-1, 0].set_xlabel("time [s] (each log from its own start)")
        fig.suptitle("residual over time (phases marked)")
        fig.tight_layout()
        figs["time"] = _png(fig)
    row = {"hip": 1, "knee": 2, "rail": 0}

    def col(arr: np.ndarray) -> Any:
        def f(nm: str, m: np.ndarray) -> np.ndarray:
            if nm in row:
                return arr[eq.sample[m], row[nm]]
            return np.einsum("mi,mi->m", eq.proj[m], arr[eq.sample[m]])
        return f

    tau3 = np.column_stack((np.zeros(len(s)), s.tau))
    for key, arr, xlabel, title in (
            ("velocity", s.v, "velocity", "residual vs velocity (a Coulomb step at zero, a "
                                          "viscous slope)"),
            ("acceleration", s.a, "acceleration", "residual vs acceleration (inertia / "
                                                  "armature slope)"),
            ("position", s.q, "position", "residual vs position (spring, offset or gravity "
                                          "error)"),
            ("torque", tau3, "measured torque [N m]", "residual vs measured torque (gain "
                                                      "error, saturation knee)")):
        if wanted(key):
            figs[key] = _scatter(eq, r, col(arr), xlabel, title)
    # lag scan: how much a pure delay d would remove
    lags = np.array([0, 1, 2, 3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 30]) * 1e-3
    base = float(np.sum(r ** 2))
    imp = []
    for d in lags:
        f = eq.effect_force(make_effect("delay", {"seconds": float(d)}), model) if d > 0 else 0.0
        imp.append(1 - float(np.sum((r - f) ** 2)) / base if base > 0 else 0.0)
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.plot(lags * 1e3, imp, "o-")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("actuation delay [ms]")
    ax.set_ylabel("fraction of residual removed")
    ax.set_title("lag scan of residual vs torque (delay)")
    fig.tight_layout()
    figs["lag"] = _png(fig)
    # phase x equation heat map
    phases = [p for p in ("hanging", "flight", "touchdown", "liftoff", "stance")
              if np.any(eq.phase == p)]
    H = np.full((len(phases), len(names)), np.nan)
    for i, p in enumerate(phases):
        for j, nm in enumerate(names):
            m = (eq.phase == p) & (eq.name == nm)
            if m.any():
                H[i, j] = np.sqrt(np.mean(r[m] ** 2))
    fig, ax = plt.subplots(figsize=(1.8 * len(names) + 2, 0.8 * len(phases) + 1.5))
    im = ax.imshow(H, cmap="magma_r", aspect="auto")
    ax.set_xticks(range(len(names)), names)
    ax.set_yticks(range(len(phases)), phases)
    for i in range(len(phases)):
        for j in range(len(names)):
            if np.isfinite(H[i, j]):
                ax.text(j, i, f"{H[i, j]:.2f}", ha="center", va="center", color="tab:cyan")
    fig.colorbar(im, ax=ax, label="RMS residual [N m]")
    ax.set_title("where the error sits (phase x equation)")
    fig.tight_layout()
    figs["heatmap"] = _png(fig)
    return figs


def staircase_figure(steps: list[dict[str, Any]]) -> str:
    """The error staircase as each effect is added."""
    labels = ["model"] + [f"+ {s['added']}" for s in steps[1:]]
    names = sorted({k for s in steps for k in s["residual"]})
    fig, ax = plt.subplots(figsize=(7, 3.6))
    x = np.arange(len(steps))
    for nm in names:
        ax.step(x, [s["residual"].get(nm, np.nan) for s in steps], where="mid", marker="o",
                label=nm)
    ax.set_xticks(x, labels, rotation=20)
    ax.set_ylabel("RMS residual [N m]")
    ax.set_yscale("log")
    ax.set_title("error staircase")
    ax.legend()
    fig.tight_layout()
    return _png(fig)


def _phase_table(eq: Equations, r: np.ndarray) -> tuple[list[str], list[str], np.ndarray]:
    names = [n for n in EQUATIONS if np.any(eq.name == n)]
    phases = [p for p in ("hanging", "flight", "touchdown", "liftoff", "stance")
              if np.any(eq.phase == p)]
    H = np.full((len(phases), len(names)), np.nan)
    for i, p in enumerate(phases):
        for j, nm in enumerate(names):
            m = (eq.phase == p) & (eq.name == nm)
            if m.any():
                H[i, j] = np.sqrt(np.mean(r[m] ** 2))
    return names, phases, H


def before_after_figure(eq: Equations, r_before: np.ndarray, r_after: np.ndarray,
                        floor: dict[str, float]) -> str:
    """Plot the residual RMS by phase and equation, before and after, on one colour scale.

    The scale is logarithmic so both show; each cell is also given in units of its equation's
    floor.
    """
    from matplotlib.colors import LogNorm

    names, phases, Hb = _phase_table(eq, r_before)
    _, _, Ha = _phase_table(eq, r_after)
    fl = np.array([floor.get(nm, np.nan) for nm in names])
    lo = float(np.nanmin(np.concatenate([Hb.ravel(), Ha.ravel(), fl]))) * 0.8
    hi = float(np.nanmax(np.concatenate([Hb.ravel(), Ha.ravel()]))) * 1.05
    norm = LogNorm(vmin=max(lo, 1e-6), vmax=max(hi, 2 * lo))
    fig, axes = plt.subplots(1, 2, figsize=(3.6 * len(names) + 3, 0.8 * len(phases) + 2.2),
                             squeeze=False)
    im = None
    for ax, H, title in ((axes[0, 0], Hb, "before"), (axes[0, 1], Ha, "after")):
        im = ax.imshow(H, cmap="magma_r", aspect="auto", norm=norm)
        ax.set_xticks(range(len(names)), [f"{nm}\n(floor {f:.3g})" for nm, f in
                                          zip(names, fl, strict=True)])
        ax.set_yticks(range(len(phases)), phases)
        for i in range(len(phases)):
            for j in range(len(names)):
                if np.isfinite(H[i, j]):
                    ax.text(j, i, f"{H[i, j]:.3g}\n{H[i, j] / fl[j]:.1f}x floor", ha="center",
                            va="center", color="tab:cyan", fontsize=8)
        ax.set_title(f"{title}: RMS residual [N m]")
    fig.colorbar(im, ax=axes[0].tolist(), label="RMS residual [N m] (one scale)")
    fig.suptitle("before and after the correction (phase x equation)")
    return _png(fig)


def floor_figure(steps: list[dict[str, Any]], floor: dict[str, float], tolerance: float) -> str:
    """Residual RMS per equation as each effect is added, against the noise floor."""
    names = [n for n in EQUATIONS if n in floor]
    fig, ax = plt.subplots(figsize=(7.5, 3.8))
    x = np.arange(len(names))
    width = 0.8 / max(1, len(steps))
    for k, st in enumerate(steps):
        label = "model" if st["added"] is None else f"+ {st['added']}"
        ax.bar(x + (k - (len(steps) - 1) / 2) * width,
               [st["residual"].get(nm, np.nan) for nm in names], width, label=label)
    for j, nm in enumerate(names):
        ax.hlines(floor[nm], j - 0.45, j + 0.45, color="k", lw=2,
                  label="noise floor" if j == 0 else None)
        ax.hlines(tolerance * floor[nm], j - 0.45, j + 0.45, color="k", lw=1, ls="--",
                  label=f"{tolerance:g} x floor" if j == 0 else None)
    ax.set_xticks(x, names)
    ax.set_yscale("log")
    ax.set_ylabel("RMS residual [N m]")
    ax.set_title("residual against the noise floor (estimated from each log's sensor noise)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return _png(fig)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "inf" if v == float("inf") else f"{v:.4g}"
    if isinstance(v, dict):
        return ", ".join(f"{k} {_fmt(x)}" for k, x in v.items())
    if isinstance(v, list):
        return ", ".join(_fmt(x) for x in v) or "none"
    return str(v)


def _cell(v: Any) -> str:
    """A summary value as HTML: a list of records becomes a table."""
    if isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
        keys = list(dict.fromkeys(k for x in v for k in x))
        head = "".join(f"<th>{html.escape(k)}</th>" for k in keys)
        body = "".join("<tr>" + "".join(f"<td>{html.escape(_fmt(x.get(k, '')))}</td>"
                                        for k in keys) + "</tr>" for x in v)
        return f"<table><tr>{head}</tr>{body}</table>"
    return html.escape(_fmt(v))


def write_report(path: str | Path, title: str, summary: dict[str, Any], figures: dict[str, str],
                 notes: list[str] | None = None) -> Path:
    """Write the HTML page: a summary table, notes and the figures (inline PNG)."""
    rows = []
    for k, v in summary.items():
        rows.append(f"<tr><th>{html.escape(k)}</th><td>{_cell(v)}</td></tr>")
    imgs = "\n".join(f'<figure><img alt="{html.escape(k)}" src="data:image/png;base64,{v}">'
                     f"<figcaption>{html.escape(k)}</figcaption></figure>"
                     for k, v in figures.items())
    note_html = "".join(f"<li>{html.escape(n)}</li>" for n in (notes or []))
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>
body {{ font-family: sans-serif; margin: 2em; max-width: 1200px; }}
table {{ border-collapse: collapse; }} th, td {{ border: 1px solid #ccc; padding: 4px 8px;
text-align: left; vertical-align: top; }} pre {{ margin: 0; font-size: 12px; }}
figure {{ margin: 1.5em 0; }} img {{ max-width: 100%; }}
</style></head>
<body>
<h1>{html.escape(title)}</h1>
<ul>{note_html}</ul>
<table>{''.join(rows)}</table>
{imgs}
<script>
window.addEventListener("load", () => {{
  const imgs = Array.from(document.images);
  document.body.dataset.images = imgs.length;
  document.body.dataset.imagesLoaded = imgs.filter(i => i.complete && i.naturalWidth > 0).length;
}});
</script>
</body></html>
"""
    p = Path(path)
    p.write_text(page, encoding="utf-8")
    return p


def write_figures(folder: str | Path, figures: dict[str, str]) -> list[str]:
    """Write each figure (base64 PNG) as ``folder/<name>.png``; returns the paths."""
    import re

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, data in figures.items():
        slug = re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_")
        p = out / f"{slug}.png"
        p.write_bytes(base64.b64decode(data))
        paths.append(str(p))
    return paths

