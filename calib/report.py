"""The self-contained HTML report of compare / diagnose / rail-friction (PNG plots inline)."""

from __future__ import annotations

import base64
import html
import io
import re
from pathlib import Path
from typing import Any

import numpy as np

from hopper_rt.calib.residual import EQUATIONS, Equations
from hopper_rt.core.effects import make_effect
from hopper_rt.core.plots import plt

__all__ = ["write_report", "write_figures", "residual_figures", "comparison_heatmap",
           "before_after_figure", "floor_figure", "staircase_figure", "png", "CAPTIONS",
           "figure_file"]

PHASES = ("hanging", "stance", "flight", "touchdown", "liftoff")
"""The analysis phases, in the order plots list them."""

PHASE_POINT_COLORS = {"hanging": "tab:gray", "stance": "tab:green", "flight": "tab:blue",
                      "touchdown": "tab:orange", "liftoff": "tab:purple"}

_UNITS = {"velocity": ("rad/s", "m/s"), "acceleration": ("rad/s²", "m/s²"),
          "position": ("rad", "m"), "measured torque": ("N m", "N")}
"""(joint rows, rail row) units of each plotted quantity."""

RESIDUAL_UNITS = {"hip": "N m", "knee": "N m", "rail": "N", "stance_power": "N m"}
"""Units of each equation's residual (the stance equation is the null-space projection of the
generalized force; with the foot pinned its hip and knee parts dominate: N m)."""

CAPTIONS = {
    "time": "Residual over time, coloured by phase (the logs one after another).",
    "velocity": "Residual against velocity: a step at zero is Coulomb friction, a slope viscous "
                "friction.",
    "acceleration": "Residual against acceleration: a slope is a missing inertia (armature).",
    "position": "Residual against position: a slope or an offset is a spring, an encoder offset "
                "or a gravity error.",
    "torque": "Residual against the measured torque: a slope is a torque-gain error, a knee a "
              "saturation.",
    "lag": "Lag scan: the fraction of the residual a pure actuation delay would remove.",
    "heatmap": "Where the error sits: RMS residual by phase and equation.",
    "before and after": "RMS residual by phase and equation, before and after, on one colour "
                        "scale; the after panel gives the fall in %.",
    "staircase": "Error staircase: the RMS residual as each effect is added.",
    "resimulation": "Forward re-simulation with the logged torques against the measured angles "
                    "(thesis Fig. 6.9).",
}
"""Figure captions by figure key (a ``before: `` or ``after: `` prefix is kept in front)."""


def png(fig: Any) -> str:
    """Render ``fig`` as a base64 PNG (and close it)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _xlabel(nm: str, quantity: str) -> str:
    joint_unit, rail_unit = _UNITS[quantity]
    if nm == "stance_power":
        return f"{quantity} along the stance null space [{joint_unit}, {rail_unit}]"
    return f"{nm} {quantity} [{rail_unit if nm == 'rail' else joint_unit}]"


_MAX_POINTS = 6000
"""Points drawn per panel and phase (every row still counts in the binned means and tables)."""


def _thin(n: int) -> int:
    return max(1, n // _MAX_POINTS)


def _scatter(eq: Equations, r: np.ndarray, x_of: Any, quantity: str, title: str) -> str:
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
        ax.set_xlabel(_xlabel(nm, quantity))
        ax.set_ylabel(f"{nm} residual [{RESIDUAL_UNITS[nm]}]")
        ax.set_title(nm)
    fig.suptitle(title)
    fig.tight_layout()
    return png(fig)


def _time_figure(eq: Equations, r: np.ndarray) -> str:
    """Plot the residual over time, points coloured by phase, the logs one after another."""
    names = [n for n in EQUATIONS if np.any(eq.name == n)]
    # each log starts where the previous one ended (plus a gap), so logs do not overlap
    t = eq.t.astype(float).copy()
    starts = []
    offset = 0.0
    for seg in np.unique(eq.segment):
        m = eq.segment == seg
        t0, t1 = float(eq.t[m].min()), float(eq.t[m].max())
        t[m] = eq.t[m] - t0 + offset
        starts.append(offset)
        offset += (t1 - t0) * 1.02 + 1e-3
    fig, axes = plt.subplots(len(names), 1, figsize=(11, 2.2 * len(names) + 0.6),
                             squeeze=False, sharex=True)
    for ax, nm in zip(axes[:, 0], names, strict=True):
        m = eq.name == nm
        for ph in PHASES:
            pm = m & (eq.phase == ph)
            if pm.any():
                k = _thin(int(pm.sum()))
                ax.plot(t[pm][::k], r[pm][::k], ".", ms=1.5, color=PHASE_POINT_COLORS[ph],
                        label=ph)
        for x in starts[1:]:
            ax.axvline(x, color="k", lw=0.8, ls=":")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylabel(f"{nm} [{RESIDUAL_UNITS[nm]}]")
    handles = {h.get_label(): h for ax in axes[:, 0] for h in ax.lines if h.get_marker() == "."}
    axes[0, 0].legend([plt.Line2D([], [], ls="", marker="o", color=h.get_color())
                       for h in handles.values()], list(handles), fontsize=8, ncol=len(handles),
                      loc="upper right", title="phase", title_fontsize=8)
    axes[-1, 0].set_xlabel("time [s] (the logs one after another, dotted lines between them)")
    fig.suptitle("residual over time, coloured by phase")
    fig.tight_layout()
    return png(fig)


def _phase_table(eq: Equations, r: np.ndarray, phases: list[str], names: list[str]
                 ) -> np.ndarray:
    """RMS residual (phases x equations), NaN where a phase has no such equation."""
    H = np.full((len(phases), len(names)), np.nan)
    for i, p in enumerate(phases):
        for j, nm in enumerate(names):
            m = (eq.phase == p) & (eq.name == nm)
            if m.any():
                H[i, j] = np.sqrt(np.mean(r[m] ** 2))
    return H


def _heat_panel(ax: Any, H: np.ndarray, phases: list[str], names: list[str], norm: Any,
                text: Any) -> Any:
    im = ax.imshow(H, cmap="magma_r", aspect="auto", norm=norm)
    ax.set_xticks(range(len(names)), names)
    ax.set_yticks(range(len(phases)), phases)
    for i in range(len(phases)):
        for j in range(len(names)):
            if np.isfinite(H[i, j]):
                dark = norm(H[i, j]) > 0.55
                ax.text(j, i, text(i, j), ha="center", va="center", fontsize=9,
                        color="white" if dark else "black")
    return im


def comparison_heatmap(eq_before: Equations, r_before: np.ndarray, eq_after: Equations,
                       r_after: np.ndarray, labels: tuple[str, str] = ("before", "after")
                       ) -> str:
    """Before and after side by side: RMS residual by phase and equation on one colour scale.

    Args:
        eq_before: the equations of the "before" model.
        r_before: their residual.
        eq_after: the equations of the "after" model (the same logs).
        r_after: their residual.
        labels: the panel titles.

    Returns:
        A base64 PNG; each "after" cell carries the fall of its error in %.

    """
    from matplotlib.colors import Normalize

    phases = [p for p in PHASES if np.any(eq_before.phase == p) or np.any(eq_after.phase == p)]
    names = [n for n in EQUATIONS if np.any(eq_before.name == n) or np.any(eq_after.name == n)]
    before = _phase_table(eq_before, r_before, phases, names)
    after = _phase_table(eq_after, r_after, phases, names)
    top = float(np.nanmax(np.concatenate((before.ravel(), after.ravel()))))
    norm = Normalize(vmin=0.0, vmax=top if np.isfinite(top) and top > 0 else 1.0)
    fig, axes = plt.subplots(1, 2, figsize=(3.6 * len(names) + 2.5, 0.8 * len(phases) + 2.2),
                             sharey=True, layout="constrained")
    _heat_panel(axes[0], before, phases, names, norm, lambda i, j: f"{before[i, j]:.2f}")

    def after_text(i: int, j: int) -> str:
        b, a = before[i, j], after[i, j]
        fall = f"\n({100 * (a / b - 1):+.0f} %)" if np.isfinite(b) and b > 0 else ""
        return f"{a:.2f}{fall}"

    im = _heat_panel(axes[1], after, phases, names, norm, after_text)
    for ax, label in zip(axes, labels, strict=True):
        ax.set_title(label if len(label) < 60 else "..." + label[-57:], fontsize=9)
        ax.set_xlabel("equation")
    axes[0].set_ylabel("phase")
    fig.colorbar(im, ax=list(axes), label="RMS residual [N m; rail N] (one scale)")
    fig.suptitle("where the error sits, before and after")
    return png(fig)


def residual_figures(eq: Equations, r: np.ndarray, model: Any,
                     only: tuple[str, ...] | None = None) -> dict[str, str]:
    """Plot the diagnostics of a residual (name -> base64 PNG; ``only`` picks some)."""
    s = eq.samples
    figs: dict[str, str] = {}

    def want(key: str) -> bool:
        return only is None or key in only

    if want("time"):
        figs["time"] = _time_figure(eq, r)
    row = {"hip": 1, "knee": 2, "rail": 0}

    def col(arr: np.ndarray) -> Any:
        def f(nm: str, m: np.ndarray) -> np.ndarray:
            if nm in row:
                return arr[eq.sample[m], row[nm]]
            return np.einsum("mi,mi->m", eq.proj[m], arr[eq.sample[m]])
        return f

    if want("velocity"):
        figs["velocity"] = _scatter(eq, r, col(s.v), "velocity", "residual vs velocity "
                                    "(a Coulomb step at zero, a viscous slope)")
    if want("acceleration"):
        figs["acceleration"] = _scatter(eq, r, col(s.a), "acceleration",
                                        "residual vs acceleration (inertia / armature slope)")
    if want("position"):
        figs["position"] = _scatter(eq, r, col(s.q), "position",
                                    "residual vs position (spring, offset or gravity error)")
    if want("torque"):
        tau3 = np.column_stack((np.zeros(len(s)), s.tau))
        figs["torque"] = _scatter(eq, r, col(tau3), "measured torque",
                                  "residual vs measured torque (gain error, saturation knee)")
    if want("lag"):
        figs["lag"] = _lag_figure(eq, r, model)
    if want("heatmap"):
        phases = [p for p in PHASES if np.any(eq.phase == p)]
        names = [n for n in EQUATIONS if np.any(eq.name == n)]
        H = _phase_table(eq, r, phases, names)
        from matplotlib.colors import Normalize

        top = float(np.nanmax(H)) if np.isfinite(H).any() else 1.0
        norm = Normalize(vmin=0.0, vmax=top if top > 0 else 1.0)
        fig, ax = plt.subplots(figsize=(1.8 * len(names) + 2, 0.8 * len(phases) + 1.5))
        im = _heat_panel(ax, H, phases, names, norm, lambda i, j: f"{H[i, j]:.2f}")
        fig.colorbar(im, ax=ax, label="RMS residual [N m; rail N]")
        ax.set_xlabel("equation")
        ax.set_ylabel("phase")
        ax.set_title("where the error sits (phase x equation)")
        fig.tight_layout()
        figs["heatmap"] = png(fig)
    return figs


def _lag_figure(eq: Equations, r: np.ndarray, model: Any) -> str:
    """How much of the residual a pure actuation delay would remove."""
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
    return png(fig)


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
    return png(fig)


def before_after_figure(eq: Equations, r_before: np.ndarray, r_after: np.ndarray,
                        floor: dict[str, float]) -> str:
    """Plot the residual RMS by phase and equation, before and after, on one colour scale.

    The scale is logarithmic so both show (the fall is often 10-50x); each cell is also given in
    units of its equation's noise floor.
    """
    from matplotlib.colors import LogNorm

    phases = [p for p in PHASES if np.any(eq.phase == p)]
    names = [n for n in EQUATIONS if np.any(eq.name == n)]
    Hb = _phase_table(eq, r_before, phases, names)
    Ha = _phase_table(eq, r_after, phases, names)
    fl = np.array([floor.get(nm, np.nan) for nm in names])
    lo = float(np.nanmin(np.concatenate([Hb.ravel(), Ha.ravel(), fl]))) * 0.8
    hi = float(np.nanmax(np.concatenate([Hb.ravel(), Ha.ravel()]))) * 1.05
    norm = LogNorm(vmin=max(lo, 1e-6), vmax=max(hi, 2 * lo))
    fig, axes = plt.subplots(1, 2, figsize=(3.6 * len(names) + 3, 0.8 * len(phases) + 2.2),
                             sharey=True, layout="constrained")
    for ax, H, title in ((axes[0], Hb, "before"), (axes[1], Ha, "after")):
        im = _heat_panel(ax, H, phases, names, norm,
                         lambda i, j, H=H: f"{H[i, j]:.3g}\n{H[i, j] / fl[j]:.1f}x floor")
        ax.set_xticks(range(len(names)), [f"{nm}\n(floor {f:.3g})" for nm, f in
                                          zip(names, fl, strict=True)])
        ax.set_title(f"{title}: RMS residual [N m; rail N]")
    axes[0].set_ylabel("phase")
    fig.colorbar(im, ax=list(axes), label="RMS residual [N m; rail N] (one log scale)")
    fig.suptitle("before and after the correction (phase x equation)")
    return png(fig)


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
                  label="noise floor" if j == 0 else "_nolegend_")
        ax.hlines(tolerance * floor[nm], j - 0.45, j + 0.45, color="k", lw=1, ls="--",
                  label=f"{tolerance:g} x floor" if j == 0 else "_nolegend_")
    ax.set_xticks(x, names)
    ax.set_yscale("log")
    ax.set_ylabel("RMS residual [N m]")
    ax.set_title("residual against the noise floor (estimated from each log's sensor noise)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return png(fig)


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


def caption(key: str) -> str:
    """Caption a figure key: ``before: velocity`` -> ``Before: Residual against ...``."""
    prefix, sep, base = key.rpartition(": ")
    text = CAPTIONS.get(base, base)
    return f"{prefix.capitalize()}: {text}" if sep else text


def figure_file(key: str) -> str:
    """Name the PNG file of a figure key: ``before: velocity`` -> ``before-velocity.png``."""
    return re.sub(r"[^a-z0-9]+", "-", key.lower()).strip("-") + ".png"


def write_report(path: str | Path, title: str, summary: dict[str, Any], figures: dict[str, str],
                 notes: list[str] | None = None) -> Path:
    """Write the HTML page: a summary table, notes and the figures (inline PNG).

    Each figure is also saved next to the page as a PNG file (:func:`figure_file`), for
    slides and lab notes.
    """
    rows = []
    for k, v in summary.items():
        rows.append(f"<tr><th>{html.escape(k)}</th><td>{_cell(v)}</td></tr>")
    imgs = "\n".join(f'<figure><img alt="{html.escape(k)}" src="data:image/png;base64,{v}">'
                     f"<figcaption>{html.escape(caption(k))}</figcaption></figure>"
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
    for k, v in figures.items():
        (p.parent / figure_file(k)).write_bytes(base64.b64decode(v))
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

