"""Figures of experiments and sweeps (matplotlib, written as PNG).

The paper's Figures 9-12: true against estimated positions per height (3-D and
horizontal views), mean error against height, error CDF and error histogram.
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from ..io import atomic_write_bytes
from .sweeps import sweep_poses


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path: Path) -> None:
    buf = io.BytesIO()
    # Fixed metadata keeps the PNG bytes reproducible.
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight", metadata={"Software": None})
    _plt().close(fig)
    atomic_write_bytes(path, buf.getvalue())


def _ok(rows, scenario, solver):
    return [r for r in rows if r["scenario"] == scenario and r["solver"] == solver and r["status"] == "ok"]


def _curves(rows, scenarios, solvers):
    """(label, successful fixes) for every scenario and solver that has any."""
    for sc in scenarios:
        for solver in solvers:
            ok = _ok(rows, sc, solver)
            if ok:
                yield f"{sc} / {solver}", ok


def experiment_figures(exp, rows: list, out: Path) -> list:
    """Write fig09-fig12 for every scenario (the 'exact' solver, or the first one)."""
    plt = _plt()
    written = []
    scen = [r.name for r in exp.scenarios]
    solvers = list(exp.scenarios[0].solvers)
    main_solver = "exact" if "exact" in solvers else solvers[0]
    for sc in scen:
        ok = _ok(rows, sc, main_solver)
        if not ok:
            continue
        heights = sorted({round(r["true_z_m"], 6) for r in ok})
        if len(heights) > 12:
            continue  # random heights: no per-height views (fig_leds_in_view instead)
        # Fig. 9: 3-D view (top row) and horizontal view (bottom row) per height.
        fig = plt.figure(figsize=(4.0 * len(heights), 8.0))
        for k, h in enumerate(heights):
            rs = [r for r in ok if round(r["true_z_m"], 6) == h]
            t = np.array([[r["true_x_m"], r["true_y_m"], r["true_z_m"]] for r in rs])
            e = np.array([[r["x_m"], r["y_m"], r["z_m"]] for r in rs])
            ax = fig.add_subplot(2, len(heights), k + 1, projection="3d")
            ax.scatter(*(100 * t.T), c="tab:blue", marker="o", s=30, label="true")
            ax.scatter(*(100 * e.T), c="tab:red", marker="x", s=20, label="estimated")
            ax.set_xlabel("x (cm)")
            ax.set_ylabel("y (cm)")
            ax.set_zlabel("z (cm)")
            ax.set_zlim(100 * h - 10, 100 * h + 10)
            ax.set_title(f"({'abcdefgh'[k]}) height {100 * h:.0f} cm")
            if k == 0:
                ax.legend(loc="upper left", fontsize=8)
            ax2 = fig.add_subplot(2, len(heights), len(heights) + k + 1)
            ax2.scatter(100 * t[:, 0], 100 * t[:, 1], c="tab:blue", marker="o", s=40, label="true")
            ax2.scatter(100 * e[:, 0], 100 * e[:, 1], c="tab:red", marker="x", s=20, label="estimated")
            ax2.set_aspect("equal")
            ax2.set_xlim(-40, 40)
            ax2.set_ylim(-40, 40)
            ax2.grid(alpha=0.3)
            ax2.set_xlabel("x (cm)")
            ax2.set_ylabel("y (cm)")
            ax2.set_title(f"({'efghijkl'[k]}) horizontal view, {100 * h:.0f} cm")
        fig.suptitle(f"Fig. 9 - positioning results ({sc}, {main_solver} solver)")
        p = out / f"fig09_positions_{sc}.png"
        _save(fig, p)
        written.append(p)

    # Fig. 10: mean error against height, every scenario and solver.
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, ok in _curves(rows, scen, solvers):
        hs = sorted({round(r["true_z_m"], 6) for r in ok})
        m = [np.mean([r["error_3d_m"] for r in ok if round(r["true_z_m"], 6) == h]) for h in hs]
        ax.plot(100 * np.array(hs), 100 * np.array(m), "o-", label=label)
    ax.axhline(1.99, color="k", ls="--", lw=1, label="paper: mean 1.99 cm")
    ax.set_xlabel("camera height (cm)")
    ax.set_ylabel("mean 3-D error (cm)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    ax.set_title("Fig. 10 - positioning error against height")
    p = out / "fig10_error_vs_height.png"
    _save(fig, p)
    written.append(p)

    # Fig. 11: CDF of the 3-D error.
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, ok in _curves(rows, scen, solvers):
        e = np.sort([100 * r["error_3d_m"] for r in ok])
        ax.plot(e, np.arange(1, e.size + 1) / e.size, label=label)
    ax.axvline(3.0, color="k", ls="--", lw=1, label="paper: 90 % < 3 cm")
    ax.axvline(3.85, color="grey", ls=":", lw=1, label="paper: max 3.85 cm")
    ax.set_xscale("log")
    ax.set_xlabel("3-D positioning error (cm)")
    ax.set_ylabel("CDF")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    ax.set_title("Fig. 11 - CDF of the positioning error")
    p = out / "fig11_error_cdf.png"
    _save(fig, p)
    written.append(p)

    # Fig. 12: histogram, one panel per scenario (main solver).
    fig, axes = plt.subplots(1, len(scen), figsize=(5 * len(scen), 3.8), squeeze=False)
    for ax, sc in zip(axes[0], scen):
        ok = _ok(rows, sc, main_solver)
        if ok:
            e = np.array([100 * r["error_3d_m"] for r in ok])
            ax.hist(e, bins=30, color="tab:blue", edgecolor="white")
            ax.axvline(e.mean(), color="tab:red", label=f"mean {e.mean():.2f} cm")
            ax.axvline(1.99, color="k", ls="--", lw=1, label="paper mean 1.99 cm")
            ax.legend(fontsize=7)
        ax.set_xlabel("3-D positioning error (cm)")
        ax.set_ylabel("fixes")
        ax.set_title(f"Fig. 12 - {sc} / {main_solver}")
    p = out / "fig12_error_histogram.png"
    _save(fig, p)
    written.append(p)
    if any(r.get("n_in_view") not in (None, "") for r in rows) and len({r.get("n_in_view") for r in rows}) > 2:
        written.append(leds_in_view_figure(rows, scen, solvers, out / "fig_leds_in_view.png"))
    return written


def leds_in_view_figure(rows: list, scenarios: list, solvers: list, path: Path) -> Path:
    """3-D error percentiles (50/90/95 %) of the ok fixes, and the share not ok, against the LEDs
    in view (labels: every luminaire imaged) and the LEDs detected (what locate had)."""
    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    for row, (key, what) in enumerate((("n_in_view", "LEDs in view (labels)"), ("n_detected", "LEDs detected"))):
        for sc in scenarios:
            for solver in solvers:
                rs = [r for r in rows if r["scenario"] == sc and r["solver"] == solver]
                ns = sorted({int(r[key]) for r in rs})
                for q, ls in ((50, "-"), (90, "--"), (95, ":")):
                    xs, ys = [], []
                    for n in ns:
                        e = [100 * r["error_3d_m"] for r in rs if int(r[key]) == n and r["status"] == "ok"]
                        if e:
                            xs.append(n)
                            ys.append(np.percentile(e, q))
                    axes[row, 0].plot(xs, ys, ls, marker="o", ms=3, label=f"{solver} p{q}")
                frac = [np.mean([r["status"] != "ok" for r in rs if int(r[key]) == n]) for n in ns]
                axes[row, 1].plot(ns, [100 * f for f in frac], marker="o", ms=3, label=f"{solver}")
        axes[row, 0].set_yscale("log")
        axes[row, 0].set_xlabel(what)
        axes[row, 0].set_ylabel("3-D error of ok fixes (cm)")
        axes[row, 0].legend(fontsize=7)
        axes[row, 1].set_xlabel(what)
        axes[row, 1].set_ylabel("fixes suspect or failed (%)")
        # A share in percent: from 0, and at least to 1 % so that none at all reads as none.
        axes[row, 1].set_ylim(0.0, max(1.0, axes[row, 1].get_ylim()[1]))
        axes[row, 1].legend(fontsize=7)
    fig.suptitle("Error percentiles against the number of LEDs")
    _save(fig, path)
    return path


def sweep_figures(exp, rows: list, out: Path) -> list:
    """Error against height, yaw and tilt (median and p90 per value, each solver)."""
    plt = _plt()

    written = []
    for run in exp.scenarios:
        axes_of = {i: (a, v) for i, (a, v, _) in enumerate(sweep_poses(exp.sweep, run.dataset.seed))}
        for axis, label, unit in (("height_m", "camera height", "m"), ("yaw_deg", "yaw", "deg"),
                                  ("tilt_deg", "unknown camera tilt", "deg")):
            fig, ax = plt.subplots(figsize=(6.5, 4))
            for solver in run.solvers:
                rs = [r for r in rows if r["scenario"] == run.name and r["solver"] == solver
                      and axes_of[r["pose_index"]][0] == axis]
                vals = sorted({axes_of[r["pose_index"]][1] for r in rs})
                med, p90, fail = [], [], []
                for v in vals:
                    e = [r["error_3d_m"] for r in rs if axes_of[r["pose_index"]][1] == v and r["status"] == "ok"]
                    n = sum(1 for r in rs if axes_of[r["pose_index"]][1] == v)
                    med.append(100 * np.median(e) if e else np.nan)
                    p90.append(100 * np.percentile(e, 90) if e else np.nan)
                    fail.append(n - len(e))
                line, = ax.plot(vals, med, "o-", label=f"{solver} median")
                ax.plot(vals, p90, "--", color=line.get_color(), alpha=0.7, label=f"{solver} p90")
                for v, m, f in zip(vals, med, fail):
                    if f:
                        ax.annotate(f"{f} failed", (v, m if np.isfinite(m) else 1.0), fontsize=6)
            ax.set_yscale("log")
            ax.set_xlabel(f"{label} ({unit})")
            ax.set_ylabel("3-D error (cm)")
            ax.grid(alpha=0.3, which="both")
            ax.legend(fontsize=7)
            ax.set_title(f"{exp.name} / {run.name}: error against {label}")
            p = out / f"error_vs_{axis.split('_')[0]}_{run.name}.png"
            _save(fig, p)
            written.append(p)
    return written


# -- LED-ID reports ------------------------------------------------------------

def _wrap(text: str, width: int) -> str:
    import textwrap

    return "\n".join(textwrap.wrap(text, width))


def _fig_png(fig) -> bytes:
    import io

    b = io.BytesIO()
    # No timestamp metadata: the same results give the same bytes.
    fig.savefig(b, format="png", metadata={"Software": None})
    return b.getvalue()


def plot_confusion(cm: np.ndarray, ids: list, title: str, path: Path) -> None:
    plt = _plt()

    n = len(ids)
    rows = cm.sum(axis=1, keepdims=True)
    frac = np.divide(cm, rows, out=np.zeros(cm.shape), where=rows > 0)
    size = 3.2 + 0.17 * n
    fig, ax = plt.subplots(figsize=(size + 1.0, size), dpi=110)
    im = ax.imshow(frac, cmap="Blues", vmin=0, vmax=1)
    ax.set_xticks(range(n), [str(i) for i in ids], fontsize=7 if n > 16 else 9, rotation=90 if n > 16 else 0)
    ax.set_yticks(range(n), [str(i) for i in ids], fontsize=7 if n > 16 else 9)
    ax.set_xlabel("predicted LED-ID")
    ax.set_ylabel("true LED-ID")
    ax.set_title(_wrap(title, 70), fontsize=9)
    if n <= 16:
        for i in range(n):
            for j in range(n):
                if cm[i, j]:
                    ax.text(j, i, str(cm[i, j]), ha="center", va="center", fontsize=7,
                            color="white" if frac[i, j] > 0.5 else "black")
    else:
        # Too small for numbers: circle the off-diagonal cells that hold errors.
        ii, jj = np.nonzero((cm > 0) & ~np.eye(n, dtype=bool))
        ax.scatter(jj, ii, s=30, facecolors="none", edgecolors="red", linewidths=0.8)
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label="fraction of true ID's detections")
    fig.tight_layout()
    buf = _fig_png(fig)
    plt.close(fig)
    atomic_write_bytes(path, buf)


def plot_accuracy_vs_height(bins: list, title: str, path: Path) -> None:
    plt = _plt()

    fig, ax = plt.subplots(figsize=(5.0, 3.2), dpi=110)
    xs = [0.5 * (b["z_lo_m"] + b["z_hi_m"]) for b in bins if b["n"]]
    ys = [100 * b["accuracy"] for b in bins if b["n"]]
    w = bins[0]["z_hi_m"] - bins[0]["z_lo_m"] if bins else 0.1
    bars = ax.bar(xs, ys, width=0.85 * w, color="#4a7fb5")
    for b, n in zip(bars, [b["n"] for b in bins if b["n"]]):
        ax.text(b.get_x() + b.get_width() / 2, 2, f"n={n}", ha="center", fontsize=7, color="white", rotation=90)
    ax.set_xlabel("camera height z (m)")
    ax.set_ylabel("accuracy (%)")
    ax.set_ylim(0, 102)
    ax.set_title(_wrap(title, 60), fontsize=9)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    buf = _fig_png(fig)
    plt.close(fig)
    atomic_write_bytes(path, buf)
