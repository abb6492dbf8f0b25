"""The documentation's pictures (docs/method.md) of the paper's open problems, from the shipped experiments:
``python -m sketchex.tools.figures docs/`` writes ``multiview.png`` (one example from a front
and a side stroke: in each view, each stroke's own example and the example from both) and ``volume.png`` (a
squashed stroke with ``keep_depth`` and with ``preserve``, seen from the stroke's view and
from the side)."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from ..camera import Camera
from ..draw.picture import _shades
from ..example import pipeline
from ..example.shared.metrics import silhouette_fidelity
from ..experiment.load import load_mesh
from ..experiment.runner import compute
from ..experiment.schema import load_experiment

ROOT = Path(__file__).resolve().parents[2]


def _draw(ax, mesh, X, cam, title, stroke=None, rest=True, colour=(0.95, 0.72, 0.25)):
    """The surface of ``X`` as ``cam`` sees it, shaded, over the rest shape's silhouette."""
    from matplotlib.collections import PolyCollection  # here: 0.1-0.25 s to import, and only the figures need it

    def layer(Y, tint, alpha):
        P, d = cam.project(Y, check=False)
        order, rgb = _shades(SimpleNamespace(V=Y), SimpleNamespace(camera=cam, F=mesh.F, depth=d))
        rgb = np.clip(rgb * np.asarray(tint) / 0.8, 0, 1)
        ax.add_collection(PolyCollection(P[mesh.F[order]], facecolors=rgb[order], edgecolors=rgb[order], linewidths=0.2, alpha=alpha))

    if rest:
        layer(mesh.V, (0.75, 0.75, 0.78), 0.35)
    layer(X, colour, 1.0)
    if stroke is not None:
        S = np.vstack([stroke, stroke[:1]])
        ax.plot(S[:, 0], S[:, 1], color="#d62728", lw=1.8)
    ax.set_xlim(0, cam.width)
    ax.set_ylim(cam.height, 0)
    ax.set_aspect("equal")
    ax.axis("off")
    ax.set_title(title, fontsize=9)


def multiview_figure(out: Path) -> Path:
    import matplotlib  # here: 0.1-0.25 s to import, and only the figures need it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    exp = load_experiment(ROOT / "experiments" / "two_view_example.toml")
    exp = exp.model_copy(update={"simulation": None})
    res = compute(exp)
    mv = next(iter(res.multiview.values()))
    mesh = res.mesh
    k = len(mv.fits)
    fig, axes = plt.subplots(k, k + 1, figsize=(3.5 * (k + 1), 3.7 * k))
    for row, fit in zip(axes, mv.fits):  # a row per view: each stroke's own example, then the one from both
        cam = exp.view(fit.view).camera()
        stroke = res.examples[fit.stroke].stroke
        for ax, other in zip(row, mv.fits):
            ex = res.examples[other.stroke]
            fid = silhouette_fidelity(cam.project(ex.X, check=False)[0], mesh.F, stroke).iou
            _draw(ax, mesh, ex.X, cam, f"{fit.view} view: {other.view} stroke's own example\n(IoU with the {fit.view} stroke {fid:.3f})", stroke)
        _draw(row[k], mesh, mv.X, cam, f"{fit.view} view: the example from both\n(IoU {fit.iou:.3f}, Hausdorff {100 * fit.hausdorff_rel:.1f}%)", stroke)
    fig.suptitle(f"two_view_example.toml: one example ({mv.name!r}) from a front and a side stroke (red); grey: the rest shape", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    out = Path(out)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def volume_figure(out: Path) -> Path:
    import matplotlib  # here: 0.1-0.25 s to import, and only the figures need it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    exp = load_experiment(ROOT / "experiments" / "squash_volume.toml")
    mesh = load_mesh(exp)
    s = exp.strokes[0]
    cam = exp.view(s.view).camera()
    side = Camera(eye=(5.0, 0.0, 0.0), target=(0.0, 0.0, 0.0), projection="orthographic", ortho_height=4.2)  # room for the depth preserve gives back
    mp = pipeline.prepare_mesh(mesh)
    vp = pipeline.prepare_view(mesh, cam, s.view)
    fig, axes = plt.subplots(1, 4, figsize=(14, 3.8))
    for k, volume in enumerate(("keep_depth", "preserve")):
        ex = pipeline.make_example(mp, vp, s.points, s.name, dataclasses.replace(pipeline.Options(), volume=volume))
        st = ex.stats
        _draw(axes[2 * k], mesh, ex.X, cam, f"{volume}: the stroke's view\n(IoU {st.iou:.3f})", ex.stroke)
        _draw(axes[2 * k + 1], mesh, ex.X, side, f"{volume}: from the side\n(volume {100 * st.volume_ratio:.0f}% of rest)")
    fig.suptitle("squash_volume.toml: a squashed stroke, depths kept (the paper) or scaled along the view rays to give the rest volume back; grey: the rest shape", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    out = Path(out)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(argv=None) -> None:
    folder = Path((argv or sys.argv[1:] or ["docs"])[0])
    folder.mkdir(parents=True, exist_ok=True)
    for f in (multiview_figure(folder / "multiview.png"), volume_figure(folder / "volume.png")):
        print(f"wrote {f}")


if __name__ == "__main__":
    main()
