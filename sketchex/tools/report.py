"""The benchmark's rows as tables (``bench.md``, and ``docs/benchmarks.md`` with ``--docs``), CSV, JSON and Pareto plots.
Reads :class:`sketchex.tools.rows.Row` fields; measures nothing."""

from __future__ import annotations

import csv
import json
import os
import platform
import shutil
from datetime import date
from pathlib import Path

import numpy as np

from .bench_future import MULTIVIEW_MIN_IOU


def pareto(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points no other point beats on both time and error (lower is better)."""
    idx = []
    for i, (t, e) in enumerate(points):
        if not any((t2 <= t and e2 <= e) and (t2 < t or e2 < e) for j, (t2, e2) in enumerate(points) if j != i):
            idx.append(i)
    return idx


def _n(x: float) -> str:
    return f"{x:,.0f}"


def _table(intro: str | None, header: list[str], body: list[str]) -> list[str]:
    """Markdown lines of one table (``body`` rows already formatted), with an intro line."""
    return ([intro, ""] if intro else []) + ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + body + [""]


def _methods(rows) -> list[str]:
    meth = [r for r in rows if r.section == "methods"]
    if not meth:
        return []
    cell = lambda r: f"{r.iou:.3f} / {100 * r.hausdorff_rel:.1f}% / {r.folds} / {r.inverted_tets}"  # noqa: E731
    body = []
    for case in dict.fromkeys(r.case for r in meth):
        a, b = (next(r for r in meth if r.case == case and r.method == m) for m in ("paper", "improved"))
        body.append(f"| {case} | {_n(a.tets)} | {cell(a)} | {cell(b)} | {1000 * b.seconds:.0f} |")
    return _table("**The two methods** (`pipeline.method`: the paper's, taken literally, against the default, `improved`), one stroke each:", ["case", "tets", "paper: IoU / Hausdorff / folds / inverted", "improved: IoU / Hausdorff / folds / inverted", "improved, ms per stroke"], body)


def _real(rows) -> list[str]:
    real = [r for r in rows if r.section == "real"]
    if not real:
        return []
    body, stage_body = [], []
    stages = ["fit", "arap", "unproject", "repair", "outline"]
    for name in dict.fromkeys(r.mesh for r in real):
        for view in dict.fromkeys(r.view for r in real if r.mesh == name):
            cells = []
            for method in ("paper", "improved"):
                g = [r for r in real if r.mesh == name and r.view == view and r.method == method]
                ms = [1000 * r.seconds for r in g]
                cells.append(f"{min(r.iou for r in g):.3f} / {100 * max(r.hausdorff_rel for r in g):.1f}% / {sum(r.folds for r in g)} / {sum(r.inverted_tets for r in g)} / "
                             f"{np.median(ms):.0f} ({max(ms):.0f}) / {sum(bool(r.failed) for r in g)}" if g else "")
            imp = [r for r in real if r.mesh == name and r.view == view and r.method == "improved"]
            body.append(f"| {name} | {_n(imp[0].vertices)} / {_n(imp[0].tets)} | {view} | {cells[0]} | {cells[1]} | {imp[0].prepare_seconds:.2f} |")
            stage_body.append(f"| {name}, {view} | " + " | ".join(f"{np.median([1000 * r.stages.get(k, 0.0) for r in imp]):.1f}" for k in stages)
                              + f" | {np.median([1000 * r.evaluate_seconds for r in imp]):.0f} | {max(r.rounds for r in imp)} |")
    return (_table("**Real meshes** (strokes made from each view's outline: itself, inflated 1.1, squashed 0.7, sheared, an ellipse and a square around it; "
                   "worst of the six strokes, ms per stroke as median (max) with the example's checks, failed = strokes whose example fails its checks):",
                   ["mesh", "vertices / tets", "view", "paper: IoU / Hausdorff / folds / inverted / ms / failed", "improved: IoU / Hausdorff / folds / inverted / ms / failed",
                    "improved per-view preparation, s"], body)
            + _table("Per stage, improved method, median ms per stroke (outline: the refit rounds' re-tracing; evaluation, the silhouette measured for the checks and the rounds, apart):",
                     ["mesh, view", *stages, "evaluation", "most rounds"], stage_body))


def _volume(rows) -> list[str]:
    vol = [r for r in rows if r.section == "volume"]
    if not vol:
        return []
    body = []
    for r in (r for r in vol if r.variant == "keep_depth"):
        p = next(q for q in vol if q.variant == "preserve" and (q.mesh, q.view, q.stroke) == (r.mesh, r.view, r.stroke))
        body.append(f"| {r.mesh} ({_n(r.tets)} tets) | {r.view} | {r.stroke} | {r.volume_ratio:.3f} / {r.tet_volume_ratio_min:.2f} / {r.iou:.4f} / {1000 * r.seconds:.0f} | "
                    f"{p.volume_ratio:.4f} / {p.tet_volume_ratio_min:.2f} / {p.iou:.4f} / {p.inverted_tets} / {1000 * p.seconds:.0f} | {p.seconds / r.seconds:.1f}x |")
    return _table("**Volume** (`pipeline.volume`; strokes made from the front view's outline, squashed 0.7 and inflated 1.1; ms per example without its checks, best of 3):",
                  ["mesh", "view", "stroke", "keep_depth: volume / rest, smallest tet ratio, IoU, ms", "preserve: volume / rest, smallest tet ratio, IoU, inverted, ms", "time, preserve / keep_depth"], body)


def _checks(r) -> str:
    if not r.failed:
        return "pass"

    low = [v for v, i in r.series["iou"].items() if i < MULTIVIEW_MIN_IOU]
    return f"fails: IoU below {MULTIVIEW_MIN_IOU:g} in {', '.join(low)}" if low and r.inverted_tets == 0 else f"fails: {r.failed}"


def _multiview(rows) -> list[str]:
    mv = [r for r in rows if r.section == "multiview"]
    if not mv:
        return []
    body = [f"| {r.mesh} ({_n(r.tets)} tets) | {r.view} | {r.stroke} | " + ", ".join(f"{v} {i:.4f}" for v, i in r.series["iou"].items())
            + f" | {r.inverted_tets} | {r.rounds} | {1000 * r.stages['single_view_examples']:.0f} + {1000 * r.stages['combine']:.0f} | {_checks(r)} |" for r in mv]
    return _table("**Several views, one example** (each view's stroke is its outline scaled (horizontally, vertically) about its centre: narrower in front "
                  "(0.75, 1), longer from the side (1.25, 1), from the top (0.75, 1.25); contradicting: the side's 20% lower than the front's; checks at IoU 0.97):",
                  ["mesh", "views", "strokes", "IoU per view", "inverted tets", "rounds", "ms: single-view examples + combining (rounds and their checks included)", "checks"], body)


def _examples(rows) -> list[str]:
    res = [r for r in rows if r.section == "examples" and r.knob == "resolution"]
    if not res:
        return []
    out = _table("**Example generation** (triangle stroke, front view, after the per-view preparation):",
                 ["mesh", "method", "ms per stroke", "per-view + per-mesh preparation, s", "IoU", "inverted tets"],
                 [f"| sphere, {_n(r.tets)} tets | {r.method} | {1000 * r.seconds:.1f} | {r.prepare_seconds:.2f} | {r.iou:.4f} | {r.inverted_tets} |" for r in res])
    imp = [r for r in res if r.method == "improved"]
    stages = [k for k in imp[0].stages if k not in ("total", "evaluate")]
    out += _table("Per stage, improved method (ms per stroke; the same runs):", ["mesh", *stages],
                  [f"| sphere, {_n(r.tets)} tets | " + " | ".join(f"{1000 * r.stages.get(k, 0.0):.2f}" for k in stages) + " |" for r in imp])
    line = []
    g = [r for r in rows if r.knob == "growth" and r.section == "examples"]
    if g:
        line.append(f"Per-stroke time grows like tets^{g[0].exponent:.2f}.")
    fresh = [r for r in rows if r.knob == "baseline" and r.variant == "fresh"]
    shared = [r for r in rows if r.knob == "baseline" and r.variant == "shared"]
    if fresh and shared:
        line.append(f"Baseline: a fresh view preparation per stroke costs {1000 * fresh[0].seconds:.0f} ms against {1000 * shared[0].seconds:.0f} ms shared ({_n(fresh[0].tets)} tets).")
    return out + [" ".join(line), ""]


def _simulation(rows) -> list[str]:
    sim = [r for r in rows if r.section == "simulation"]
    speed = [r for r in sim if r.knob == "speed"]
    out = []
    if speed:
        body = []
        for r in speed:
            if r.variant != "compiled":
                continue
            ref = next((x for x in speed if x.case == r.case and x.variant == "numpy"), None)
            one = next((x for x in speed if x.case == r.case and x.variant == "one thread"), None)
            peer = r.peer_steps_per_second
            ratio = lambda x: f"{x.steps_per_second / peer:.2f}" if peer and x else ""  # noqa: E731
            body.append(f"| {r.case} | {_n(peer) if peer else ''} | {_n(r.steps_per_second)} | {ratio(r)} | {_n(one.steps_per_second) if one else ''} | {ratio(one)} | "
                        f"{_n(ref.steps_per_second) if ref else ''} |")
        out += _table("**Simulation** (steps per second, dt = 1/300 s, a drop onto a floor; a run recording every 5th step, its frames recorded inside the compiled calls (100 steps a call, about 10 ms a call where the run picks its build); "
                      f"compiled: as a run picks it (the serial build below {speed[0].parallel_from} vertices, from there the faster of it and the threaded one, as the run goes); one thread: the serial build; medians of 3 runs; Koyama's C++: his code on one thread, 32-bit, "
                      "built for this processor, figures of issue 16; the 2k and 10k boxes are lattices over his box's extent with his examples interpolated):",
                      ["mesh", "Koyama's C++, one thread", "sketchex, compiled", "ratio", "sketchex, one thread", "ratio", "numpy reference"], body)
        line = []
        loop = [r for r in sim if r.knob == "baseline"]
        if loop:
            line.append(f"Baseline, a Python loop over clusters with one SVD each: {_n(loop[0].steps_per_second)} steps/s on the box.")
        g, ge = [r for r in sim if r.knob == "growth"], [r for r in sim if r.knob == "growth_examples"]
        if g:
            line.append(f"Step time grows like vertices^{g[0].exponent:.2f}.")
        if ge:
            e = ge[0]
            line.append(f"With examples it grows like examples^{e.exponent:.2f} (1 to 8 on the box: {1e6 * e.seconds_per_example:.1f} us per example on {1e6 * e.seconds_at_zero:.1f} us).")
        out += [" ".join(line), ""]
    ko = [r for r in sim if r.knob == "koyama"]
    if ko:
        out += _table("Koyama's demo (a box with his four examples, dropped on a floor, 1,500 steps, recording every 5th; weights and energies in `bench_koyama.png`):",
                      ["examples", "vertices / tets", "steps/s (stepping)", "max speed, m/s", "min tet volume ratio", "weights at the end (rest, bend, twist, shear, shrink)"],
                      [f"| {r.case} | {_n(r.vertices)} / {_n(r.tets)} | {_n(r.steps_per_second)} | {r.series['max_speed']:.2f} | {r.series['min_tet_volume_ratio']:.2f} | "
                       f"{', '.join(f'{w:.2f}' for w in r.series['weights'][-1])} |" for r in ko])
    num = [r for r in sim if r.knob == "part" and r.variant == "numpy"]
    com = [r for r in sim if r.knob == "part" and r.variant == "compiled"]
    if num or com:
        us = lambda r: ("" if r is None else "< 0.5" if r.seconds < 0.5e-6 else f"{1e6 * r.seconds:.1f}")  # noqa: E731  (the compiled parts' resolution: a call's own cost taken off)
        pairs = [(num[i] if i < len(num) else None, com[i] if i < len(com) else None) for i in range(max(len(num), len(com)))]
        out += _table("Cost of each part of one step on the box with its four examples, microseconds (the compiled parts run serially here, on a falling box, each part timed in every step, a call's own cost taken off; the threaded build runs all but the few robust rotations and the weight solve on both cores):",
                      ["numpy reference part", "us", "compiled part", "us"], [f"| {a.setting if a else ''} | {us(a)} | {b.setting if b else ''} | {us(b)} |" for a, b in pairs])
    dts = [r for r in sim if r.knob == "dt"]
    if dts:
        out += _table("Trajectory error against a run at dt = 1/3000 s (0.5 s of a drop with the bend example; `alpha` scaled with dt^2 so the material is the same):",
                      ["dt", "steps/s", "x real time", "trajectory error (of the diagonal)", "weight error"],
                      [f"| 1/{round(1 / r.dt)} | {_n(r.steps_per_second)} | {r.sim_seconds_per_second:.0f} | {100 * r.trajectory_error:.2f}% | {r.weight_error:.3f} |" for r in dts])
    polar = [r for r in sim if r.knob == "polar" and r.difference_to_numpy is not None]
    if polar:
        out += [f"The compiled step's Newton polar decomposition differs from the numpy step's SVD by {polar[0].difference_to_numpy:.1e} (relative positions after 0.5 s).", ""]
    return out


def _iterations(r) -> str:
    """Iterations a step of a fem row (shape matching's step has none)."""
    return "" if r.variant == "shape_matching" else f"{r.stages['iterations']:.1f}"


def _material(rows) -> list[str]:
    drops = [r for r in rows if r.section == "material" and r.knob in ("drop", "real")]
    out = []
    if drops:
        body = [f"| {r.case} | {r.variant} | {r.tets:,} | {100 * r.error:.2f}% | {100 * r.stages['end_error']:.2f}% | {r.stages['inverted_max']} ({100 * r.stages['inverted_max_fraction']:.2f}%) / "
                f"{r.inverted_tets} | {r.volume_ratio:.4f} | {r.stages['speed_ratio']:.2f} | {r.stages['min_tet_volume_ratio']:.2f} | {_iterations(r)} | "
                f"{r.sim_seconds_per_second:.2f} |" for r in drops]
        out += _table(f"**The material** (`sketchex bench --section material`): a body dropped {0.3} m onto a floor, dt = 1/{round(1 / drops[0].dt)} s for the fem solver "
                      "(shape matching: its own 1/300 s and alpha 0.2); shape error: RMS distance to the rest shape after the best rigid fit, over the diagonal:",
                      ["mesh", "material", "tets", "largest shape error", "at the end", "tets inverted: most / at the end", "volume at the end", "fastest point / impact speed",
                       "min tet volume ratio", "iterations a step", "simulated s per s"], body)
    speed = [r for r in rows if r.section == "material" and r.knob == "speed"]
    if speed:
        out += _table("Speed, both cores, a drop with Koyama's four examples: fem at dt = 1/30 s, shape matching at its 1/300 s:",
                      ["mesh", "solver", "dt", "simulated s per s", "steps/s", "iterations a step"],
                      [f"| {r.case}, 4 examples | {r.variant} | 1/{round(1 / r.dt)} | {r.sim_seconds_per_second:.2f} | {r.steps_per_second:,.0f} | {_iterations(r)} |"
                       for r in speed])
    parts = [r for r in rows if r.section == "material" and r.knob == "part"]
    if parts:
        out += _table(f"Cost of each part of a fem step on the {parts[0].vertices:,}-vertex lattice with four examples, ms a step (serially; the threaded build runs the tets' and points' passes on both cores):",
                      ["part", "ms a step"], [f"| {r.setting} | {1e3 * r.seconds:.2f} |" for r in parts])
    return out


def bench_markdown(rows) -> str:
    """The tables (method comparison, real meshes, speed and accuracy) from benchmark rows."""
    out = _methods(rows) + _real(rows) + _volume(rows) + _multiview(rows) + _examples(rows) + _simulation(rows) + _material(rows)
    kern, cold = [r for r in rows if r.knob == "kernels"], [r for r in rows if r.knob == "compile"]
    if kern:
        first = f"; the first compile, with an empty cache, took {cold[0].seconds:.1f} s" if cold else ""
        out += [f"Numba kernels: compiled on first use and cached on disk; loading them from the cache took {kern[0].seconds:.2f} s in this run{first}.", ""]
    v = {r.variant: r for r in rows if r.section == "cache" and r.knob == "views"}
    sw = {r.variant: r for r in rows if r.section == "cache" and r.knob == "sweep"}
    if len(v) == 2 and len(sw) == 2:
        out += [f"**Work a scene does not need:** five strokes in one run {v['together'].seconds:.2f} s against five runs {v['apart'].seconds:.2f} s; a four-point `simulation.alpha` sweep "
                f"{sw['cold'].seconds:.2f} s without the example cache, {sw['cached'].seconds:.2f} s with it.", ""]
    return "\n".join(out)


def write_bench(rows, out: Path) -> list[Path]:
    """``bench.json``, ``bench.csv`` (one column per field, stages flattened), ``bench.md`` and the plots."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plain = [r.as_dict() for r in rows]
    (out / "bench.json").write_text(json.dumps(plain, indent=2, default=float))
    (out / "bench.md").write_text(bench_markdown(rows) + "\n")
    flat = [{**{k: v for k, v in d.items() if k not in ("stages", "series")}, **{f"stage_{k}": v for k, v in d["stages"].items()}} for d in plain]
    cols = list(dict.fromkeys(k for d in flat for k in d))
    with open(out / "bench.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(flat)
    return [out / "bench.csv", out / "bench.json", out / "bench.md"] + _plots(rows, out)


KEPT = "## Measured by hand"  # the heading of docs/benchmarks.md's section that write_docs keeps


def write_docs(rows, plots: list[Path], docs: Path) -> list[Path]:
    """The benchmark as a documentation page: ``docs`` (markdown: every table, then the
    plots, copied beside it), saying when and where it was measured. A section of the page
    headed ``KEPT`` (figures measured by hand, not by the bench) is kept, at the end."""

    docs = Path(docs)
    docs.parent.mkdir(parents=True, exist_ok=True)
    total = next((r.seconds for r in rows if r.knob == "total"), None)
    head = ["# Benchmarks: run time against error", "",
            f"Written by `sketchex bench --docs {docs}` on {date.today().isoformat()}, {platform.machine()}, {os.cpu_count()} cores"
            + (f", {total / 60:.0f} min" if total else "") + "; run it again to refresh every figure here.", ""]
    pics = []
    for p in plots:
        if p.suffix == ".png":
            shutil.copyfile(p, docs.parent / p.name)
            pics += [f"![{p.stem.replace('_', ' ')}]({p.name})", ""]
    old = docs.read_text() if docs.exists() else ""
    kept = old[old.index(KEPT):] if KEPT in old else ""
    docs.write_text("\n".join(head) + bench_markdown(rows) + "\n" + "\n".join(pics) + ("\n" + kept if kept else ""))
    return [docs] + [docs.parent / p.name for p in plots if p.suffix == ".png"]


def _plots(rows, out: Path) -> list[Path]:
    import matplotlib  # here: 0.1-0.25 s to import, and only the plots need it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for section, title in (("examples", "example generation: time per stroke vs error"), ("simulation", "simulation: time per step vs trajectory error")):
        pts = [r for r in rows if r.section == section and r.error is not None and r.seconds]
        if not pts:
            continue
        fig, ax = plt.subplots(figsize=(7, 4.5))
        xs = [r.seconds for r in pts]
        ys = [max(r.error, 1e-16) for r in pts]
        front = set(pareto(list(zip(xs, ys))))
        for i, r in enumerate(pts):
            ax.scatter(xs[i], ys[i], s=40, c="tab:red" if i in front else "tab:blue", zorder=3)
            ax.annotate(r.setting, (xs[i], ys[i]), fontsize=6, xytext=(3, 3), textcoords="offset points")
        order = sorted(front, key=lambda i: xs[i])
        ax.plot([xs[i] for i in order], [ys[i] for i in order], "r--", lw=1, label="Pareto front")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("seconds (per stroke)" if section == "examples" else "seconds per step")
        ax.set_ylabel("1 - IoU, residual or Hausdorff" if section == "examples" else "trajectory error (fraction of diagonal)")
        ax.set_title(title)
        ax.legend()
        fig.tight_layout()
        p = out / f"bench_{section}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p)
    drops = [r for r in rows if r.section == "material" and r.knob == "drop"]
    if drops:
        mats = list(dict.fromkeys(r.variant for r in drops))
        fig, axs = plt.subplots(1, len(mats), figsize=(4.5 * len(mats), 3.6), squeeze=False, sharey=True)
        for j, mat in enumerate(mats):
            for r in (r for r in drops if r.variant == mat):
                axs[0, j].plot(r.series["times"], 100 * np.asarray(r.series["errors"]), label=f"{r.vertices:,} vertices")
            axs[0, j].set_title(mat if mat == "shape_matching" else f"fem, {mat}", fontsize=10)
            axs[0, j].set_xlabel("time, s")
            axs[0, j].legend(fontsize=7)
        axs[0, 0].set_ylabel("shape error, % of the diagonal")
        fig.suptitle("a 1 m box dropped 0.3 m, meshed at four resolutions", fontsize=10)
        fig.tight_layout()
        p = out / "bench_material.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        written.append(p)
    ko = [r for r in rows if r.section == "simulation" and r.knob == "koyama"]
    if ko:
        fig, axs = plt.subplots(2, len(ko), figsize=(6 * len(ko), 6), squeeze=False, sharex=True)
        names = ["rest", "bend", "twist", "shear", "shrink"]
        for j, r in enumerate(ko):
            t = np.asarray(r.series["times"])
            W = np.asarray(r.series["weights"])
            for i in range(W.shape[1]):
                axs[0, j].plot(t, W[:, i], label=names[i] if i < len(names) else f"example {i}")
            axs[0, j].set_title(f"Koyama's demo, {r.case}: weights")
            axs[0, j].legend(fontsize=7)
            axs[1, j].plot(t, r.series["kinetic"], label="kinetic")
            axs[1, j].plot(t, r.series["elastic"], label="shape matching")
            axs[1, j].set_yscale("symlog", linthresh=1e-3)
            axs[1, j].set_xlabel("time, s")
            axs[1, j].set_title("energies, J")
            axs[1, j].legend(fontsize=7)
        fig.tight_layout()
        p = out / "bench_koyama.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        written.append(p)
    speed = [r for r in rows if r.section == "simulation" and r.knob == "speed"]
    if speed:
        cases = list(dict.fromkeys(r.case for r in speed))
        bars = (("Koyama's C++, one thread", "tab:gray"), ("compiled (as a run picks it)", "tab:green"), ("compiled, one thread", "tab:olive"), ("numpy reference", "tab:orange"))
        fig, ax = plt.subplots(figsize=(9, 1.2 + 0.5 * len(cases)))
        h = 0.2
        for k, (label, colour) in enumerate(bars):
            vals = []
            for c in cases:
                got = {r.variant: r for r in speed if r.case == c}
                v = {0: got.get("compiled") and got["compiled"].peer_steps_per_second, 1: got.get("compiled") and got["compiled"].steps_per_second,
                     2: got.get("one thread") and got["one thread"].steps_per_second, 3: got.get("numpy") and got["numpy"].steps_per_second}[k]
                vals.append(v or 0.0)
            ax.barh(np.arange(len(cases)) + (k - 1.5) * h, vals, height=h, color=colour, label=label)
        ax.set_yticks(range(len(cases)), cases, fontsize=8)
        ax.invert_yaxis()
        ax.set_xscale("log")
        ax.set_xlabel("steps per second (dt = 1/300 s)")
        ax.legend(fontsize=8, loc="lower right")
        ax.set_title("simulation speed", fontsize=10)
        fig.tight_layout()
        p = out / "bench_speed.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p)
    return written
