"""Choosing the CPU study's training recipe by measurement (issue #12): learning curves of ``source_only``.

Each :class:`Candidate` is a schedule (iterations, optimizer and learning-rate schedule, base-loss class
weighting, bfloat16 autocast, range-image resolution, network width). :func:`measure` trains
``source_only`` with it once, keeps the backbone's weights every ``every`` iterations with the training
seconds spent so far (one thread), and *after training* evaluates every kept model on the held-out
source scans (in-domain, clear weather) and on the STF-like target, writing
``<out>/<candidate>-seed<k>.json`` atomically (a finished candidate is not rerun). :func:`report`
turns them into ``results/recipe.md`` and a figure.

The protocol: a recipe is chosen on the in-domain criteria of issue #12 alone (in-domain mIoU, every
class above 0 IoU, 16 or more above 1 %, training time). The target curves are measured and shown,
because the issue asks how resolution and loss move the weather rows, but they are not what picks the
recipe: choosing a schedule by target mIoU would be model selection on the target.
"""

from __future__ import annotations

import json
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from .errors import StfbenchError
from .taxonomy import CLASS_NAMES, SHORT_NAMES

#: Issue #12's floors for the committed study's preset, measured on the in-domain split.
IN_DOMAIN_FLOOR = 40.0  # mIoU, %
TIME_CEILING_S = 600.0  # one source_only run on one thread


@dataclass(frozen=True)
class Candidate:
    name: str
    note: str
    changes: dict[str, Any]  # Preset fields over BASE; "backbone_params" merges into BASE's


def _base():
    from .engine.presets import get_preset

    # the cpu preset's scans (320 source, 64 held out, 96 target: every class holds 2,000 points or more)
    # with the plain recipe every candidate starts from: what the cpu preset was before the measurements
    return replace(get_preset("cpu"), name="recipe", description="recipe measurement", iterations=2000,
                   checkpoint_every=10**9, class_weighting="none", lovasz=0.0, autocast=False,
                   backbone_params={})  # fmt: skip


CANDIDATES: dict[str, Candidate] = {
    c.name: c
    for c in (
        Candidate("sgd-ce", "the cpu preset's recipe (SGD 0.05, cosine, plain CE), 2000 iterations", {}),
        Candidate("sgd-weighted", "+ class-weighted CE, w = (n_c + 1)^-1/2 of each batch",
                  {"class_weighting": "inverse_sqrt"}),
        Candidate("sgd-weighted-bf16", "+ bfloat16 autocast", {"class_weighting": "inverse_sqrt", "autocast": True}),
        Candidate("adamw-onecycle-weighted-bf16", "AdamW 0.004, one-cycle (30 % rising), weighted, bf16",
                  {"class_weighting": "inverse_sqrt", "autocast": True, "optimizer": "adamw",
                   "lr_schedule": "onecycle", "lr": 0.004, "warmup": 0.3, "weight_decay": 0.01}),
        Candidate("sgd-weighted-bf16-w16", "weighted, bf16, base width 16 (twice the channels)",
                  {"class_weighting": "inverse_sqrt", "autocast": True, "backbone_params": {"channels": 16}}),
        Candidate("sgd-weighted-bf16-1024", "weighted, bf16, 64 x 1024 range image",
                  {"class_weighting": "inverse_sqrt", "autocast": True, "backbone_params": {"width": 1024}}),
        Candidate("sgd-weighted-bf16-w16-1500", "weighted, bf16, width 16, 1500 iterations (the cosine ends there)",
                  {"class_weighting": "inverse_sqrt", "autocast": True, "backbone_params": {"channels": 16},
                   "iterations": 1500}),
        Candidate("sgd-weighted-bf16-w16-1200", "weighted, bf16, width 16, 1200 iterations (the cosine ends there)",
                  {"class_weighting": "inverse_sqrt", "autocast": True, "backbone_params": {"channels": 16},
                   "iterations": 1200}),
        Candidate("sgd-weighted-bf16-w16-1000", "weighted, bf16, width 16, 1000 iterations (the cosine ends there)",
                  {"class_weighting": "inverse_sqrt", "autocast": True, "backbone_params": {"channels": 16},
                   "iterations": 1000}),
        Candidate("sgd-weighted-bf16-w16-1000-knn", "as w16-1000, scored with RangeNet++'s KNN post-processing",
                  {"class_weighting": "inverse_sqrt", "autocast": True, "iterations": 1000,
                   "backbone_params": {"channels": 16, "knn": True}}),
        Candidate("sgd-weighted-lovasz-bf16-w16-1000", "as w16-1000, + Lovász-softmax (weight 1: SalsaNext, CENet)",
                  {"class_weighting": "inverse_sqrt", "autocast": True, "lovasz": 1.0,
                   "backbone_params": {"channels": 16}, "iterations": 1000}),
        Candidate("sgd-weighted-lovasz-bf16-w16-1000-knn", "as w16-1000, + Lovász-softmax, scored with KNN",
                  {"class_weighting": "inverse_sqrt", "autocast": True, "lovasz": 1.0, "iterations": 1000,
                   "backbone_params": {"channels": 16, "knn": True}}),
        Candidate("sgd-weighted-lovasz-bf16-w16-800-knn", "as w16-1000-lovasz-knn, 800 iterations",
                  {"class_weighting": "inverse_sqrt", "autocast": True, "lovasz": 1.0, "iterations": 800,
                   "backbone_params": {"channels": 16, "knn": True}}),
        Candidate("sgd-weighted-bf16-w12", "weighted, bf16, base width 12",
                  {"class_weighting": "inverse_sqrt", "autocast": True, "backbone_params": {"channels": 12}}),
    )
}  # fmt: skip


#: The candidate the ``cpu`` preset is (a test holds them equal): chosen on the floors of issue #12.
CHOSEN = "sgd-weighted-lovasz-bf16-w16-1000-knn"


def candidate_preset(name: str):
    if name not in CANDIDATES:
        raise StfbenchError(f"unknown recipe candidate {name!r}; valid: {', '.join(CANDIDATES)}")
    base = _base()
    changes = dict(CANDIDATES[name].changes)
    backbone = {**base.backbone_params, **changes.pop("backbone_params", {})}
    return replace(base, name=f"recipe-{name}", backbone_params=backbone, **changes)


def measure(
    name: str, out: Path, seed: int = 0, every: int = 200, progress: Callable[[str], None] | None = None
) -> Path:
    """Train ``source_only`` with candidate ``name`` and write its learning curves (module docstring)."""
    import torch

    from .backbones import build_backbone, get_backbone
    from .config import as_dict, coerce
    from .engine.data import open_source, open_target, parse_spec
    from .engine.evaluate import evaluate
    from .engine.train import configure_torch, train
    from .formats import write_bytes_atomic
    from .records import config_hash, environment

    path = Path(out) / f"{name}-seed{seed}.json"
    if path.is_file():
        return path
    preset = candidate_preset(name)
    configure_torch(1, "cpu")
    backbone_params = as_dict(coerce(get_backbone(preset.backbone).Config, preset.backbone_params, "backbone"))
    source = open_source(parse_spec("synthetic-kitti", "source"), preset)
    guarded = open_target(parse_spec("synthetic-stf", "target"), preset)
    config = {
        "method": "source_only", "params": {}, "variant": "source_only", "seed": seed, "preset": preset.name,
        "schedule": preset.schedule(), "backbone": preset.backbone, "backbone_params": backbone_params,
        "source": "synthetic-kitti", "target": "synthetic-stf", "threads": 1, "device": "cpu",
        "data": {"source": source.train.fingerprint() + source.val.fingerprint(), "target": guarded.fingerprint()},
    }  # fmt: skip
    t0 = time.perf_counter()

    def step_progress(done: int, total: int, loss: float) -> None:
        if progress and (done % 100 == 0 or done == total):
            progress(f"{name}: step {done}/{total}, loss {loss:.3f}")

    with tempfile.TemporaryDirectory(prefix="stfbench-recipe-") as scratch:  # its checkpoint is not kept
        trained = train(config, config_hash(config), source.train, Path(scratch) / "run.pt", torch.device("cpu"),
                        progress=step_progress, resume=False, keep_every=every, checkpoint_every=10**9)  # fmt: skip
    target = guarded.release()  # after training; the target curves are reported, never used to choose
    points = []
    for iteration, seconds, weights in trained.kept:
        model = build_backbone(preset.backbone, **backbone_params)
        model.load_state_dict(weights)
        model.eval()
        ind = evaluate(model, source.val, torch.device("cpu")).confusion.all.score("semantickitti")
        tgt = evaluate(model, target, torch.device("cpu")).confusion.scores("semantickitti")
        points.append({
            "iteration": iteration, "train_s": round(seconds, 2),
            "in_domain": {"miou": 100 * ind.miou, "iou": [100 * float(v) for v in ind.iou]},
            "target": {"miou": 100 * tgt["all"].miou,
                       "weather": {w: 100 * r.miou for w, r in tgt.items() if w != "all"}},
        })  # fmt: skip
        if progress:
            progress(f"{name}: evaluated iteration {iteration}")
    result = {
        "format": "stfbench-recipe/1", "candidate": name, "note": CANDIDATES[name].note, "seed": seed,
        "config": config, "config_hash": config_hash(config), "points": points,
        "source_val_scans": len(source.val), "target_scans": len(target),
        "wall_s": round(time.perf_counter() - t0, 1), "environment": environment("cpu", 1),
    }  # fmt: skip
    write_bytes_atomic(path, (json.dumps(result, indent=1) + "\n").encode())
    return path


def load(out: Path) -> list[dict[str, Any]]:
    results = []
    for p in sorted(Path(out).glob("*-seed*.json")):
        try:
            r = json.loads(p.read_text())
        except (OSError, ValueError) as err:
            raise StfbenchError(f"{p}: not a recipe measurement ({err})") from None
        if r.get("format") != "stfbench-recipe/1":
            raise StfbenchError(f"{p}: not a recipe measurement (format {r.get('format')!r})")
        results.append(r)
    if not results:
        raise StfbenchError(f"{out}: no recipe measurements; run `stfbench recipe measure` first")
    return results


def verdict(point: dict[str, Any]) -> dict[str, Any]:
    """Issue #12's in-domain criteria at one point of a curve."""
    iou = np.asarray(point["in_domain"]["iou"])
    above0, above1 = int((iou > 0).sum()), int((iou > 1).sum())
    ok = (point["in_domain"]["miou"] >= IN_DOMAIN_FLOOR and above0 == len(CLASS_NAMES) and above1 >= 16
          and point["train_s"] <= TIME_CEILING_S)  # fmt: skip
    return {"above0": above0, "above1": above1, "meets": ok}


def report(out: Path, markdown: Path, figure: Path) -> tuple[Path, Path]:
    """``markdown`` (the final point of each candidate, the criteria, the classes left at 0 IoU) and
    ``figure`` (in-domain and target mIoU against training seconds)."""
    from tabulate import tabulate

    from .formats import write_bytes_atomic

    order = {name: k for k, name in enumerate(CANDIDATES)}
    results = sorted(load(out), key=lambda r: (order.get(r["candidate"], len(order)), r["candidate"], r["seed"]))
    rows = []
    for r in results:
        last = r["points"][-1]
        v = verdict(last)
        within = [p for p in r["points"] if p["train_s"] <= TIME_CEILING_S]
        best = f"{within[-1]['in_domain']['miou']:.1f} ({within[-1]['iteration']})" if within else "-"
        zero = [SHORT_NAMES[c] for c, x in enumerate(last["in_domain"]["iou"]) if x <= 0]
        weather = last["target"]["weather"]
        rows.append([_label(r), r["note"], last["iteration"], f"{last['train_s']:.0f}",
                     f"{last['in_domain']['miou']:.1f}", best, v["above0"], v["above1"],
                     f"{last['target']['miou']:.1f}",
                     *(f"{weather.get(w, float('nan')):.1f}" for w in ("dense_fog", "light_fog", "rain", "snow")),
                     "yes" if v["meets"] else "no", ", ".join(zero) or "-"])  # fmt: skip
    head = ["candidate", "what", "iterations", "train s", "in-domain mIoU",
            f"in-domain within {TIME_CEILING_S:.0f} s (iteration)", "classes > 0", "classes > 1 %", "target mIoU",
            "dense fog", "light fog", "rain", "snow", "meets #12", "in-domain classes at 0"]  # fmt: skip
    r0 = results[0]
    seeds = ", ".join(str(s) for s in sorted({r["seed"] for r in results}))
    text = "\n".join([
        "# The CPU study's training recipe, by measurement",
        "",
        "Generated by `stfbench recipe report` from `results/recipe/*.json` (`stfbench recipe measure`): "
        f"`source_only`, seeds {seeds}, synthetic KITTI-like source ({r0['config']['schedule']['source_scans']} "
        f"training scans, {r0['source_val_scans']} held-out scans: in-domain) -> STF-like target "
        f"({r0['target_scans']} val scans), one thread, beside other work on this 2-core machine (the times "
        "are comparable within one report, not with a quiet machine's). "
        "Each candidate's weights were kept every "
        f"{r0['points'][1]['iteration'] - r0['points'][0]['iteration'] if len(r0['points']) > 1 else '-'} "
        "iterations and evaluated after training; `train s` is the training time up to that point.",
        "",
        f"Issue #12's floors (in-domain): mIoU >= {IN_DOMAIN_FLOOR:.0f} %, all 19 classes above 0 IoU, 16 or "
        f"more above 1 %, a run within {TIME_CEILING_S:.0f} s. The recipe is chosen on these alone; the target "
        "columns are measured, not used to choose.",
        "",
        tabulate(rows, headers=head, tablefmt="github", disable_numparse=True),
        "",
        f"![In-domain and target mIoU against training time]({figure.name})",
        "",
        *_earlier(Path(out)),
    ])  # fmt: skip
    write_bytes_atomic(markdown, text.encode())
    _figure(results, figure)
    return markdown, figure


def _earlier(out: Path) -> list[str]:
    """A line naming the folders of earlier measurements (on worlds or code since changed), if any."""
    folders = sorted(p.name for p in out.iterdir() if p.is_dir() and any(p.glob("*-seed*.json")))
    if not folders:
        return []
    shown = ", ".join(f"`{f}/`" for f in folders)
    return [f"Earlier measurements, made on synthetic worlds since changed, are kept beside these in {shown} "
            f"(`stfbench recipe report --out results/recipe/{folders[0]}` renders them).", ""]  # fmt: skip


def _label(r: dict[str, Any]) -> str:
    return f"{r['candidate']} (seed {r['seed']})"


def _figure(results: list[dict[str, Any]], path: Path) -> None:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .formats import write_bytes_atomic

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharex=True)
    for r in results:
        t = [p["train_s"] for p in r["points"]]
        style = {"marker": "o", "ms": 3, "label": _label(r), "ls": "-" if r["seed"] == 0 else "--"}
        axes[0].plot(t, [p["in_domain"]["miou"] for p in r["points"]], **style)
        axes[1].plot(t, [p["target"]["miou"] for p in r["points"]], **style)
    axes[0].axhline(IN_DOMAIN_FLOOR, color="grey", ls="--", lw=1)
    for ax, title in zip(axes, ("in-domain (held-out source, clear)", "STF-like target (all weathers)"), strict=True):
        ax.axvline(TIME_CEILING_S, color="grey", ls=":", lw=1)
        ax.set(title=title, xlabel="training time, s (one thread)", ylabel="mIoU, %")
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_bytes_atomic(path, buf.getvalue())
