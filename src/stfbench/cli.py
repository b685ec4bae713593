"""The ``stfbench`` command line: parse, call the library, print. No logic lives here.

Every :class:`~stfbench.errors.StfbenchError` becomes one ``stfbench: error: ...`` line and exit code 2
(unusable arguments or input); commands that find problems in data exit 1.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable, Collection, Sequence

from . import __version__
from .datasets import DATASETS
from .engine.stop import Interrupted
from .errors import StfbenchError
from .metrics import PROTOCOLS
from .paths import CHECKPOINTS
from .taxonomy import LABEL_MAPS


def _count(low: int):
    """An argparse type: an integer >= ``low``, with the bound in the message."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"{value} is below {low} (expected an integer >= {low})")
        return value

    parse.__name__ = f"integer >= {low}"
    return parse


SEED, POSITIVE = _count(0), _count(1)


def _finite(what: str, within: str, ok: Callable[[float], bool], name: str):
    """An argparse type: a finite number (``what``) for which ``ok`` holds, the bound in the message."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not math.isfinite(value) or not ok(value):
            raise argparse.ArgumentTypeError(f"{text} is not a finite {within}")
        return value

    parse.__name__ = name
    return parse


DISTANCE = _finite("a number", "number above 0", lambda v: v > 0, "number > 0")
HOURS = _finite("a number of hours", "number of hours, 0 or more", lambda v: v >= 0, "hours >= 0")


def FOLDER(text: str) -> str:  # noqa: N802 (an argparse type, named as the others)
    """An argparse type: a folder's path, refused at once where a file stands there."""
    from pathlib import Path

    if Path(text).exists() and not Path(text).is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a file, not a folder")
    return text


def PRESET(text: str) -> str:  # noqa: N802 (an argparse type, named as the others)
    """An argparse type: the name of a preset (registered, or ``BASE+CHANGE``), checked before any work."""
    from .engine.presets import get_preset

    try:
        return get_preset(text).name
    except StfbenchError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _data_check(args: argparse.Namespace) -> int:
    from .check import check_tree, render

    report = check_tree(args.root, args.format, args.label_map, _progress("data check"), jobs=args.jobs)
    print(render(report))
    return 0 if report.ok else 1


def _progress(what: str):
    """A tqdm bar on stderr (hidden when stderr is not a terminal), as a ``(done, total)`` callback."""
    from tqdm import tqdm

    bar = None

    def update(done: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            bar = tqdm(total=total, desc=what, unit="scan", disable=None, leave=False)
        bar.update(done - bar.n)
        if done == total:
            bar.close()

    return update


def _severities(items: list[str]) -> dict[str, float]:
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            out[name] = float(value)
        except ValueError:
            raise StfbenchError(f"--severity {item!r}: expected WEATHER=NUMBER, e.g. dense_fog=0.06") from None
        if not sep:
            raise StfbenchError(f"--severity {item!r}: expected WEATHER=NUMBER, e.g. dense_fog=0.06")
    return out


def _synth(args: argparse.Namespace) -> int:
    from .synth.worlds import WRITERS

    kwargs = {"sensor": args.sensor, "force": args.force, "progress": _progress(f"synth {args.domain}")}
    if args.domain == "semanticstf":
        kwargs["weathers"] = [w.strip() for w in args.weathers.split(",") if w.strip()]
        kwargs["severity"] = _severities(args.severity)
        unused = [w for w in kwargs["severity"] if w not in kwargs["weathers"]]
        if unused:
            raise StfbenchError(f"--severity {unused[0]}=...: {unused[0]} is not among --weathers "
                                f"({', '.join(kwargs['weathers'])}), so it would set nothing")  # fmt: skip
    out = WRITERS[args.domain](args.out, args.scans, args.seed, **kwargs)
    print(f"wrote {args.scans} {args.domain} scans to {out}")
    return 0


def _synth_preview(args: argparse.Namespace) -> int:
    from .synth.worlds import preview

    print(f"wrote {preview(args.out, args.seed, args.layout)}")
    return 0


def _viz(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .datasets import DATASETS, guess_format
    from .viz import render_scan

    scan_path = Path(args.scan)
    if not scan_path.is_file():
        raise StfbenchError(f"{scan_path}: {'a folder, not a' if scan_path.is_dir() else 'no such'} scan file")
    fmt = args.format or guess_format(scan_path)
    labels = Path(args.labels) if args.labels else scan_path.parent.parent / "labels" / f"{scan_path.stem}.label"
    if args.labels and not labels.is_file():
        raise StfbenchError(f"{labels}: no such label file")
    dataset = DATASETS[fmt].of_files(scan_path, labels if labels.is_file() else None)
    print(f"wrote {render_scan(dataset[0], args.out, title=f'{fmt}: {scan_path.name}', extent=args.extent)}")
    return 0


class _Bars:
    """One tqdm bar per phase ("data", "train ...", "eval ..."), on stderr, hidden when not a terminal."""

    def __init__(self):
        self.bars = {}

    def __call__(self, label: str, done: int, total: int) -> None:
        from tqdm import tqdm

        phase = label.split(" (")[0]
        bar = self.bars.get(phase)
        if bar is None:
            bar = self.bars[phase] = tqdm(total=total, desc=phase, disable=None, leave=False, dynamic_ncols=True)
        if "(" in label:
            bar.set_postfix_str(label.split("(")[1].rstrip(")"), refresh=False)
        bar.update(done - bar.n)
        if done >= total:
            bar.close()
            del self.bars[phase]


def _summary(results) -> str:
    from tabulate import tabulate

    from .taxonomy import WEATHER_LABELS, WEATHERS

    rows = []
    for job, record, err in results:
        cfg = job.config
        if record is None:
            rows.append((cfg["variant"], cfg["seed"], f"failed: {err}", *[""] * (len(WEATHERS) + 1)))
            continue
        m = record["metrics"]["semantickitti"]
        cells = [f"{100 * m[w]['miou']:.1f}" if w in m else "-" for w in WEATHERS]
        t = record["timing"]
        rows.append(
            (cfg["variant"], cfg["seed"], f"{100 * m['all']['miou']:.1f}", *cells, f"{t['train_s'] + t['eval_s']:.0f}")
        )
    head = ("method", "seed", "mIoU", *(WEATHER_LABELS[w] for w in WEATHERS), "time s")
    return tabulate(rows, headers=head, tablefmt="github")


def _run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .config import parse_sets
    from .engine.run import Request, run

    request = Request(
        methods=args.method, sets=parse_sets(args.set), seeds=args.seeds, preset=args.preset, source=args.source,
        target=args.target, split=args.split, device=args.device, jobs=args.jobs, threads=args.threads,
        runs_dir=Path(args.runs),
        checkpoints=Path(args.checkpoints), force=args.force,
    )  # fmt: skip

    if args.dry_run:
        from .engine.run import preview

        return _dry_run([preview(request, _Bars())], args.jobs)
    main_rank = os.environ.get("RANK", "0") == "0"  # under torchrun only rank 0 reports (and writes)

    def report(job, record, err, reused):
        if main_rank or err:
            _report(job, record, err, reused)

    results = run(request, _Bars() if main_rank else None, report)
    if not main_rank:
        return 1 if any(err for _, _, err in results) else 0
    print()
    print(f"mIoU (%, semantickitti protocol, all 19 classes averaged) on the target's {args.split or 'default'} split:")
    print(_summary(results))
    return 1 if any(err for _, _, err in results) else 0


def _eval(args: argparse.Namespace) -> int:
    from pathlib import Path

    from tabulate import tabulate

    from .engine.run import evaluate_checkpoint

    export = Path(args.export_predictions) if args.export_predictions else None
    state, result = evaluate_checkpoint(
        Path(args.checkpoint), args.target, args.device, export, args.threads, args.scans, args.split
    )
    rows = [(tag, f"{100 * r.miou:.1f}", f"{100 * r.accuracy:.1f}", len(r.averaged_classes))
            for tag, r in result.confusion.scores(args.protocol).items()]  # fmt: skip
    print(f"{state['config']['variant']} seed {state['config']['seed']} ({args.protocol} protocol):")
    print(tabulate(rows, headers=("weather", "mIoU", "accuracy", "classes averaged"), tablefmt="github"))
    if export:
        print(f"wrote predictions under {export}/sequences")
    return 0


def _study(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .engine.run import run
    from .engine.train import check_device
    from .formats import output_folder
    from .studies import check_data, needed, parse_data, requests
    from .tables import build, render, write_all

    studies, names = needed([args.name])
    real = parse_data(args.data)
    check_data(studies, real, args.preset)
    if args.robustness and "compare" not in [s.name for s in studies]:
        raise StfbenchError(f"--robustness scores Table I's runs: study {args.name} has none")
    if args.robustness and real:
        raise StfbenchError(f"--robustness: {SYNTHETIC_TREE}; score runs on real data with "
                            "`stfbench robustness --tree TREE --data ...`")  # fmt: skip
    check_device(args.device)
    # two CPU runs fill this project's two cores; two runs on one GPU would share its memory
    jobs = args.jobs or (1 if args.device.startswith("cuda") else 2)
    tables_dir = output_folder("--tables", args.tables or default_output("tables", args.preset, real), not args.dry_run)
    figures_dir = (
        None
        if args.no_figures
        else output_folder("--figures", args.figures or default_output("figures", args.preset, real), not args.dry_run)
    )
    options = {"runs_dir": Path(args.runs), "jobs": jobs, "force": args.force, "device": args.device,
               "threads": args.threads, "checkpoints": Path(args.checkpoints)}  # fmt: skip
    if args.dry_run:
        from .engine.run import preview
        from .records import RunCosts

        costs = RunCosts(Path(args.runs))  # read once for every study
        groups = [preview(r, _Bars(), costs) for s in studies for r in requests(s, args.preset, args.seeds, real,
                                                                                   **options)]  # fmt: skip
        return _dry_run(groups, jobs)
    report = _report
    if args.robustness:
        from .robustness import Scorer

        score = Scorer(args.preset, (0, 1, 2), Path(args.robustness), Path(args.checkpoints))

        def report(job, record, err, reused) -> None:
            _report(job, record, err, reused)
            said = score(record) if record is not None and not err else None
            if said:
                print(said.line, file=sys.stderr if said.failed else sys.stdout)

    for study in studies:
        print(f"study {study.name}: {study.on(real).title}")
    batch = [r for study in studies for r in requests(study, args.preset, args.seeds, real, **options)]
    failed = any(err for _, _, err in run(batch, _Bars(), report))  # one pool for every study's runs
    tables = {name: build(name, Path(args.runs), args.preset, args.protocol, skip_unreadable=args.skip_unreadable,
                          real=real) for name in names}  # fmt: skip
    for name, group in tables.items():
        for path in write_all(name, group, tables_dir):
            print(f"wrote {path}")
    if figures_dir is not None:
        from .figures import study_figures

        for path in study_figures(tables, figures_dir):
            print(f"wrote {path}")
    for table in (t for group in tables.values() for t in group):  # the measured block; the files hold all
        print()
        print(render([table], "markdown", reported=False).rstrip())
    return 1 if failed else 0


def default_output(what: str, preset: str, real: Collection[str]) -> str:
    """Where a study's tables or figures go by default: ``results/WHAT/PRESET``, and for runs on real
    datasets ``results/WHAT/PRESET-KIND[-KIND]`` (so that they never overwrite the synthetic study's)."""
    return f"results/{what}/{'-'.join([preset, *sorted(real)])}"


def _dry_run(groups: list[list], jobs: int) -> int:
    """``--dry-run``: one line per run (reuse, resume, run or fail, with its estimate), then the totals. Each
    group is one request; :func:`~stfbench.engine.run.run` runs them all in order, ``jobs`` at a time
    (:func:`~stfbench.engine.run.wall_seconds`)."""
    from statistics import median

    from .engine.run import first_of_each, wall_seconds

    planned = first_of_each(groups)
    for p in planned:
        c = p.job.config
        where = f" at step {p.at} of {p.total}" if p.action == "resume" else ""
        if p.action == "reuse":
            cost = "complete"
        elif p.estimate is None:
            cost = p.basis
        else:
            cost = f"about {p.estimate / 60:.0f} min ({p.basis})"
        print(f"{p.action:<7}{c['variant']} seed {c['seed']}{where}: {cost}  [{p.job.record}]")
    todo = [p for p in planned if p.action in ("run", "resume")]
    failing = [p for p in planned if p.action == "fail"]
    known = [p for p in todo if p.estimate is not None]
    print(f"\n{len(planned)} runs: {len(planned) - len(todo) - len(failing)} complete, {len(todo)} to run "
          f"({sum(p.action == 'resume' for p in todo)} resumed from a checkpoint)"
          + (f", {len(failing)} would fail" if failing else "") + "; nothing was run.")  # fmt: skip
    spent = [p.estimate for p in planned if p.action == "reuse"]
    if any(t is not None for t in spent):
        timed = [t for t in spent if t is not None]
        print(f"The complete ones took {sum(timed) / 3600:.1f} h by their records' clocks ({len(timed)} "
              f"run{'s' * (len(timed) != 1)}, median "
              f"{median(timed) / 60:.1f} min a run" + (f"; {len(spent) - len(timed)} cannot say" if
              len(timed) < len(spent) else "") + ").")  # fmt: skip
    if known:
        hours, wall = sum(p.estimate for p in known) / 3600, wall_seconds(groups, jobs)
        unknown = f", not counting {len(todo) - len(known)} without an estimate" if len(known) < len(todo) else ""
        guessed = [p.estimate for p in known if p.guessed]
        guess = (f" ({len(guessed)} of them, {sum(guessed) / 3600:.1f} h, guessed from other methods' records: "
                 "a method's step can cost several times another's)") if guessed else ""  # fmt: skip
        print(f"About {hours:.1f} h of runs{unknown}{guess}, at the pace of the records the estimates are from: "
              f"with --jobs {jobs}, about {wall / 3600:.1f} h.")  # fmt: skip
    return 1 if failing else 0


_NOTED: set[tuple[str, str]] = set()  # (method, digest of the file that made the record): said once


def _report(job, record, err, reused) -> None:
    """One line per run: reused, wrote or failed (with why). The first reused record of a method made by
    another version of its file says so, with the ``git diff`` that shows what changed since (the key
    does not hold the code); the method's other records of that version are not said again."""
    from .methods import source_file

    what = "reused" if reused else ("failed" if err else "wrote")
    print(f"{what} {job.record}" + (f": {err}" if err else ""), file=sys.stderr if err else sys.stdout)
    made = (record or {}).get("method_source") if reused else None
    if made is None or (method := record["config"]["method"], made) in _NOTED:
        return
    path, digest = source_file(method)
    if made == digest:
        return
    _NOTED.add((method, made))
    print(f"  note: {job.record} was made by another version of method {method}'s file; pass --force to rerun "
          f"it with the current one{_diff_hint(record, path)}; said once for all of {method}'s records of that "
          "version", file=sys.stderr)  # fmt: skip


def _diff_hint(record: dict, path: str | None) -> str:
    """`` (`git -C CLONE diff COMMIT -- FILE` shows what changed)`` where the record names a clean commit
    that this clone has and the method's file is tracked in it; what can be said otherwise."""
    import subprocess
    from pathlib import Path

    from .records import clone_root

    commit = (record.get("environment") or {}).get("git_commit") or ""
    if commit.endswith("+dirty"):
        return f" (made from uncommitted changes to {commit[:12]}: no diff shows the code that made it)"
    clone = clone_root() if commit and path is not None else None
    if clone is None or not Path(path).resolve().is_relative_to(clone):
        return ""
    rel = Path(path).resolve().relative_to(clone).as_posix()
    try:
        known = subprocess.run(["git", "-C", str(clone), "cat-file", "-e", f"{commit}:{rel}"], capture_output=True,
                               timeout=5)  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return ""
    return f" (`git -C {clone} diff {commit[:12]} -- {rel}` shows what changed)" if known.returncode == 0 else ""


def _qualitative(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .figures import qualitative, study_checkpoints
    from .methods import get_method

    labels = tuple(get_method(name).label for name in ("source_only", "lga"))
    checkpoints = study_checkpoints(Path(args.runs), args.preset, args.seed, labels)
    print(f"wrote {qualitative(checkpoints, Path(args.out), args.street)}")
    return 0


def _corrupt(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .corruptions import CORRUPTIONS, check_out, write_tree
    from .robustness import clean_scans

    if len(args.paths) > 2:
        raise StfbenchError(f"corrupt takes [ROOT] OUT, got {len(args.paths)} paths: {' '.join(args.paths)}")
    *root, out = args.paths
    if root and not Path(root[0]).is_dir():
        raise StfbenchError(
            f"ROOT {root[0]}: {'is a file, not' if Path(root[0]).exists() else 'no such'} dataset folder"
        )
    if root and Path(root[0]).resolve().is_relative_to(Path(out).resolve()):
        raise StfbenchError(f"OUT {out}: holds the dataset ROOT {root[0]}; give a folder outside it")
    source = f"{args.format}:{root[0]}" if root else "synthetic-kitti"
    names = None if args.corruptions is None else [c.strip() for c in args.corruptions.split(",") if c.strip()]
    for name in names or []:
        CORRUPTIONS.get(name)  # an unknown name is one line naming the valid ones, before any scan is read
    check_out(out, args.force)  # a folder in the way is said before the scans are read (or generated: minutes)
    scans = clean_scans(source, args.preset, args.scans, _progress("data"))
    out = write_tree(scans, out, args.seed, corruptions=names, severities=args.severities, source=source,
                     force=args.force, progress=_progress("corrupt"))  # fmt: skip
    print(f"wrote {len(scans)} scans x {len(names or CORRUPTIONS)} corruptions x {len(args.severities)} "
          f"severities (and the clean scans) to {out}")  # fmt: skip
    return 0


def _robustness(args: argparse.Namespace) -> int:
    from dataclasses import replace
    from pathlib import Path

    from . import robustness as rb
    from .corruptions import open_tree
    from .engine.train import check_device
    from .studies import STUDIES, data_flags, parse_data
    from .tables import load_runs
    from .tables import robustness as table

    check_device(args.device)  # before a default tree is written (minutes)
    real = parse_data(args.data, need_path=False)
    if real and not args.tree:
        raise StfbenchError(f"--data: {SYNTHETIC_TREE}; give the tree to score on with --tree")
    study = STUDIES["compare"].on(real)
    runs, _, _ = load_runs(study, Path(args.runs), args.preset, offer_skip=False)
    seeds = set(args.seeds)
    chosen = [(r.label, rec) for r in runs for k, rec in sorted(r.records.items()) if k in seeds]
    if args.baseline is not None:
        study = replace(study, baseline=table.row_label(study, args.baseline))
    if not any(label == study.baseline for label, _ in chosen):
        raise StfbenchError(f"no {args.preset} record of the baseline {study.baseline} (seeds "
                            f"{', '.join(map(str, sorted(seeds)))}) under {args.runs} ({study.source} -> "
                            f"{study.target}): run `stfbench study compare --preset {args.preset}"
                            f"{data_flags(real)}` first")  # fmt: skip
    given = open_tree(args.tree) if args.tree else None
    name = rb.tree_name(given) if given else rb.DEFAULT_TREE
    if not args.force:  # missing checkpoints are said before a default tree is written (minutes)
        rb.require_checkpoints(rb.unscored(chosen, name, Path(args.out), Path(args.checkpoints)))
    tree = given or rb.default_tree(args.preset, progress=_progress("corrupt"))
    levels = rb.level_digests(tree)
    digest = rb.tree_digest(tree, levels)
    todo, done = rb.plan(chosen, tree, digest, Path(args.out), Path(args.checkpoints), args.force)
    print(f"robustness on {name} ({tree.root}): {len(done)} evaluated before, {len(todo)} to evaluate")

    def report(job, seconds):
        lent = "" if job.previous is None else (f"; the levels whose files are unchanged copied from its record on "
                                                f"tree {job.previous['tree'].get('digest')}")  # fmt: skip
        print(f"wrote {job.record} ({seconds:.0f} s{lent})")

    rb.run_all(todo, tree, digest, args.device, args.threads, report, _progress("levels"), levels)
    t = table.build(Path(args.out), args.preset, name, args.protocol, study, seeds=args.seeds,
                    runs_dir=Path(args.runs), baseline=args.baseline)  # fmt: skip
    for path in table.write_all(t, Path(args.tables or default_output("tables", args.preset, real))):
        print(f"wrote {path}")
    if not args.no_figures:
        from .figures import robustness_heatmap

        figures = Path(args.figures or default_output("figures", args.preset, real))
        print(f"wrote {robustness_heatmap(t, figures / 'robustness.png')}")
    print()
    print(table.markdown(t).rstrip())
    return 0


def _table(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .studies import STUDIES, parse_data
    from .tables import build, render, write_all

    real = parse_data(args.data, need_path=False)
    given = {"--robustness": args.robustness, "--tree": args.tree, "--seeds": args.seeds, "--baseline": args.baseline}
    if args.name != "robustness" and any(v is not None for v in given.values()):
        flag = next(k for k, v in given.items() if v is not None)
        raise StfbenchError(f"{flag} applies to `stfbench table robustness` only; table {args.name} takes the "
                            "seeds its records have")  # fmt: skip
    if args.name == "robustness" and real and not args.tree:
        raise StfbenchError(f"--data: {SYNTHETIC_TREE}; give the --tree the runs on real data were scored on")
    if args.name == "robustness" and args.skip_unreadable:
        raise StfbenchError("--skip-unreadable applies to the run tables; `table robustness` needs every record "
                            "it reads")  # fmt: skip
    if args.name == "robustness":
        from .tables import robustness as table

        if not Path(args.runs).is_dir():  # the run records each row's target mIoU is paired with
            raise StfbenchError(f"--runs {args.runs}: no such folder of run records")
        tree = args.tree or "synthetic-kitti-c"
        if "/" in tree or Path(tree).is_dir():  # a tree's folder, as `stfbench robustness --tree` takes it
            from .corruptions import open_tree
            from .robustness import tree_name

            tree = tree_name(open_tree(tree))
        t = table.build(Path(args.robustness or "results/robustness"), args.preset, tree, args.protocol,
                        STUDIES["compare"].on(real), seeds=args.seeds, runs_dir=Path(args.runs),
                        baseline=args.baseline)  # fmt: skip
        written = table.write_all(t, Path(args.out)) if args.out else []
        measured, text = table.markdown(t), lambda fmt: table.render(t, fmt)
    else:
        t = build(
            args.name, Path(args.runs), args.preset, args.protocol, skip_unreadable=args.skip_unreadable, real=real
        )
        written = write_all(args.name, t, Path(args.out)) if args.out else []
        measured, text = render(t, "markdown", reported=False), lambda fmt: render(t, fmt)
    if args.figures:
        from . import figures

        out = Path(args.figures)
        written += ([figures.robustness_heatmap(t, out / "robustness.png")] if args.name == "robustness"
                    else figures.study_figures({args.name: t}, out))  # fmt: skip
    for path in written:
        print(f"wrote {path}")
    if args.readme:
        from .tables import readme

        changed = readme.refresh(Path(args.readme), args.name, measured)
        print(f"{'wrote' if changed else 'unchanged:'} {args.readme} (table {args.name})")
    if not (args.out or args.readme or args.figures):
        print(text(args.format), end="")
    return 0


def _confusion(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .studies import parse_data
    from .tables import confusion

    real = parse_data(args.data, need_path=False)
    t = confusion.build(args.study, Path(args.runs), args.preset, args.cls, args.weather, args.part, args.by, args.top,
                        real=real)  # fmt: skip
    print(confusion.as_json(t) if args.format == "json" else confusion.markdown(t), end="")
    return 0


def _regress(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .engine.regress import TOLERANCE, check, update

    if args.update is not None:  # an unknown name is refused by update() before anything is written
        for path in update(Path(args.records), args.jobs, names=args.update or None):
            print(f"wrote {path}")
        return 0
    outcomes = check(Path(args.records), args.jobs)
    for o in outcomes:
        mode = "exact" if o.exact else f"within {TOLERANCE} mIoU points (platform differs from the record's)"
        print(f"{'ok' if o.ok else 'FAIL'} {o.variant} seed {o.seed} [{mode}]")
        for problem in o.problems:
            print(f"    {o.variant}: {problem}")
    bad = [o for o in outcomes if not o.ok]
    print(f"{len(outcomes) - len(bad)} of {len(outcomes)} regression records reproduce")
    return 1 if bad else 0


def _recipe_measure(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .recipe import CANDIDATES, measure

    for name in args.candidates or list(CANDIDATES):
        print(f"wrote {measure(name, Path(args.out), args.seed, args.every, lambda m: print(m, file=sys.stderr))}")
    return 0


def _recipe_report(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .recipe import report

    for path in report(Path(args.out), Path(args.markdown), Path(args.figure)):
        print(f"wrote {path}")
    return 0


def _bench_report(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .benchreport import write

    print(f"wrote {write(Path(args.json), Path(args.out))}")
    return 0


def _cache(args: argparse.Namespace) -> int:
    from . import cache
    from .paths import cache_root

    root = cache_root()
    if args.prune:
        pruned = cache.prune(args.idle, said=print)
        freed = sum(e.size for e in pruned.removed)
        print(f"removed {len(pruned.removed)} entries ({cache.human(freed)}) and the digests of "
              f"{pruned.digests_dropped} files that are gone from {root}")  # fmt: skip
        for e, why in pruned.kept:
            print(f"kept {e.name} ({e.state}, {cache.human(e.size)}): {why}")
        return 0
    print(cache.render(cache.entries(), root, args.idle))
    return 0


def _methods(args: argparse.Namespace) -> int:
    from tabulate import tabulate

    from .methods import describe_methods

    for name, summary, params in describe_methods():
        print(f"{name}: {summary}")
        if params:
            print(tabulate(params, headers=("parameter", "type", "default", "range", ""), tablefmt="plain"))
        print()
    return 0


def _backbones(args: argparse.Namespace) -> int:
    from tabulate import tabulate

    from .backbones import BACKBONES
    from .config import describe

    for name, cls in BACKBONES.items():
        print(f"{name}: {cls.description}")
        print(tabulate(describe(cls.Config), headers=("parameter", "type", "default", "range", ""), tablefmt="plain"))
        print()
    return 0


def _presets(args: argparse.Namespace) -> int:
    from tabulate import tabulate

    from .engine.presets import CHANGES, PRESETS

    rows = [(p.name, p.source_scans or "all", p.source_val_scans, p.target_scans or "all",
             p.iterations or f"{p.epochs} epochs", p.batch_size, p.lr, p.backbone, p.description)
            for p in PRESETS.values()]  # fmt: skip
    headers = ("preset", "source", "held out", "target", "iterations", "batch", "lr", "backbone", "")
    print(tabulate(rows, headers=headers, tablefmt="github"))
    for name, changes in CHANGES.items():
        print(f"PRESET+{name}: PRESET with {', '.join(f'{k}={v}' for k, v in changes.items())}")
    return 0


DRY_RUN = ("run nothing (only the data is prepared): list each run as complete, to resume or to run, with its "
           "time estimated from the complete records of the same variant and schedule, and the total")  # fmt: skip

DATA = ("a real dataset read in place of its synthetic twin, KIND:PATH: semantickitti (the KITTI-like source), "
        "semanticstf (the STF-like target; the Oracle trains on its train split), synlidar (Table IV's source); "
        "once per dataset")  # fmt: skip
READ_DATA = "the records of runs on real datasets (as the study's --data; the kind alone will do: semanticstf)"
SYNTHETIC_TREE = ("the default corrupted tree is of the synthetic KITTI-like source (a real one is written by "
                  "`stfbench corrupt ROOT OUT`)")  # fmt: skip


def _output_help(what: str, folder: str) -> str:
    """``--tables`` / ``--figures`` help: ``what`` says what goes where, the default folder is ``folder``'s."""
    return f"where {what} (default results/{folder}/PRESET, with -KIND for each --data)"


def build_parser() -> argparse.ArgumentParser:
    from .cache import IDLE_HOURS

    parser = argparse.ArgumentParser(
        prog="stfbench",
        description="Source-only cross-weather LiDAR segmentation: train on clear-weather scans, test on "
        "adverse-weather scans (no target labels, no fine-tuning), 19-class mIoU with seed statistics.",
        epilog="`stfbench COMMAND --help` for a command's options; the README has the workflows.",
    )
    parser.add_argument("--version", action="version", version=f"stfbench {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    data = commands.add_parser("data", help="inspect dataset trees").add_subparsers(
        dest="data_command", required=True, metavar="SUBCOMMAND"
    )
    check = data.add_parser("check", help="read every file of a tree and report all problems at once")
    check.add_argument("root", help="dataset root (the folder holding sequences/, or train/val/test/)")
    check.add_argument("--format", required=True, choices=sorted(DATASETS), help="dataset format")
    check.add_argument("--label-map", choices=sorted(LABEL_MAPS), help="override the format's default label map")
    check.add_argument("--jobs", type=POSITIVE, default=min(2, os.cpu_count() or 1),
                       help="processes reading files (default: 2, or 1 on a one-core machine)")  # fmt: skip
    check.set_defaults(func=_data_check)

    from .synth.sensors import SENSORS
    from .taxonomy import WEATHERS

    synth = commands.add_parser("synth", help="write synthetic dataset trees").add_subparsers(
        dest="domain", required=True, metavar="DOMAIN"
    )
    helps = {
        "semantickitti": "KITTI-like clear-weather source (sequences 00 train, 08 val)",
        "synlidar": "SynLiDAR-like simulated source",
        "semanticstf": "STF-like adverse-weather target (train/val/test with weather lists)",
        "semanticstf-clear": "the STF-like val streets before the weather (the clear target), as SemanticKITTI",
    }
    for domain, text in helps.items():
        p = synth.add_parser(domain, help=text)
        p.add_argument("out", help="output folder (refused if it holds files, unless --force)")
        p.add_argument("--scans", type=POSITIVE, required=True, help="number of scans")
        p.add_argument("--seed", type=SEED, default=0, help="random seed (default 0)")
        p.add_argument("--sensor", choices=sorted(SENSORS), help="override the domain's sensor")
        p.add_argument("--force", action="store_true", help="replace a non-empty output folder")
        if domain == "semanticstf":
            p.add_argument("--weathers", default=",".join(WEATHERS), help="comma-separated (default: all four)")
            p.add_argument("--severity", action="append", default=[], metavar="WEATHER=VALUE",
                           help="fix a weather's severity instead of drawing it per scan")  # fmt: skip
        p.set_defaults(func=_synth)
    prev = synth.add_parser("preview", help="picture one street: KITTI-like clear beside each STF-like weather")
    prev.add_argument("out", help="PNG file")
    prev.add_argument("--seed", type=SEED, default=0)
    prev.add_argument("--layout", choices=("straight", "junction", "residential", "open"))
    prev.set_defaults(func=_synth_preview)

    viz = commands.add_parser("viz", help="bird's-eye view and range image of one scan file")
    viz.add_argument("scan", help="a .bin scan file")
    viz.add_argument("--labels", help="its .label file (default: ../labels/<stem>.label if present)")
    viz.add_argument("--format", choices=sorted(DATASETS), help="default: semanticstf inside a SemanticSTF tree")
    viz.add_argument("--out", required=True, help="PNG file to write")
    viz.add_argument("--extent", type=DISTANCE, default=40.0, help="half-width of the bird's-eye view, m")
    viz.set_defaults(func=_viz)

    run = commands.add_parser("run", help="train and evaluate methods over seeds; writes one record per run")
    run.add_argument("--method", nargs="+", default=["all"], help="method names, or all (default)")
    run.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="a method parameter")
    run.add_argument("--seeds", nargs="+", type=SEED, default=[0, 1, 2])
    run.add_argument("--preset", type=PRESET, default="quick", help="ci, quick, cpu or paper (default quick)")
    from .engine.data import kinds

    specs = ", ".join(k if synthetic else f"{k}:PATH" for k, (_, synthetic) in kinds().items())
    run.add_argument("--source", default="synthetic-kitti", help=f"its train split; one of {specs}")
    run.add_argument("--target", default="synthetic-stf", help="its evaluated split (SemanticSTF and SemanticKITTI: "
                     "val); a kind as --source")  # fmt: skip
    run.add_argument("--split", help="the target's split to evaluate (default: the dataset's, val)")
    run.add_argument("--device", default="cpu", help="cpu or cuda[:N]")
    run.add_argument("--jobs", type=POSITIVE, default=1, help="runs in parallel (separate processes, one thread each)")
    run.add_argument("--threads", type=POSITIVE, default=1,
                     help="torch threads per run (recorded; results depend on it)")  # fmt: skip
    run.add_argument("--runs", type=FOLDER, default="results/runs", help="records folder (default results/runs)")
    run.add_argument("--checkpoints", type=FOLDER, default=str(CHECKPOINTS), help="checkpoint folder")
    run.add_argument("--force", action="store_true", help="rerun even where a complete record exists")
    run.add_argument("--dry-run", action="store_true", help=DRY_RUN)
    run.set_defaults(func=_run)

    ev = commands.add_parser("eval", help="evaluate a saved model on a target")
    ev.add_argument("checkpoint")
    ev.add_argument("--target", default="synthetic-stf", help=f"one of {specs}")
    ev.add_argument("--split", help="the split to evaluate (default: the dataset's, val; SemanticKITTI val is 08)")
    ev.add_argument("--scans", type=POSITIVE, help="evaluate this many target scans (default: the checkpoint's preset)")
    ev.add_argument("--device", default="cpu")
    ev.add_argument("--threads", type=POSITIVE, default=1)
    ev.add_argument("--protocol", default="semantickitti", choices=PROTOCOLS)
    ev.add_argument("--export-predictions", metavar="DIR", help="write sequences/XX/predictions/*.label in raw ids")
    ev.set_defaults(func=_eval)

    from .tables import FORMATS, TABLES

    study = commands.add_parser("study", help="run the runs a table needs (reusing complete records), then write it")
    study.add_argument("name", choices=(*TABLES, "all"),
                       help="compare (with weather), ablation, synlidar, bridge or all")  # fmt: skip
    study.add_argument("--preset", type=PRESET, default="cpu", help="schedule (default cpu, the committed study)")
    study.add_argument("--seeds", nargs="+", type=SEED,
                       help="default: the committed study's (compare 0-4; ablation, synlidar, bridge 0-2)")  # fmt: skip
    study.add_argument("--data", action="append", default=[], metavar="KIND:PATH", help=DATA)
    study.add_argument("--device", default="cpu", help="cpu or cuda[:N] (part of each run's record key: a later "
                       "`study --dry-run` or `table` of the same runs names it too)")  # fmt: skip
    study.add_argument("--threads", type=POSITIVE, default=1,
                       help="torch threads per run (recorded; results depend on it)")  # fmt: skip
    study.add_argument("--jobs", type=POSITIVE, help="runs in parallel (default 2 on the CPU, 1 on CUDA)")
    study.add_argument("--runs", type=FOLDER, default="results/runs", help="records folder (default results/runs)")
    study.add_argument("--checkpoints", type=FOLDER, default=str(CHECKPOINTS),
                       help=f"checkpoint folder (default {CHECKPOINTS}; --robustness scores those)")  # fmt: skip
    study.add_argument("--tables", type=FOLDER, help=_output_help("the tables go", "tables"))
    study.add_argument("--figures", type=FOLDER, help=_output_help("the figures go", "figures"))
    study.add_argument("--no-figures", action="store_true", help="write the tables only")
    study.add_argument("--protocol", default="semantickitti", choices=PROTOCOLS)
    study.add_argument("--force", action="store_true", help="rerun even where a complete record exists")
    skip_help = "leave out records that cannot be read (listed under the table) instead of failing"
    study.add_argument("--skip-unreadable", action="store_true", help=skip_help)
    study.add_argument("--dry-run", action="store_true", help=DRY_RUN)
    study.add_argument("--robustness", metavar="OUT", type=FOLDER,
                       help="score each Table I run of seeds 0-2 on the corrupted tree as soon as it is trained, "
                       "while its checkpoint is here, into OUT (as `stfbench robustness --out OUT`)")  # fmt: skip
    study.set_defaults(func=_study)

    corrupt = commands.add_parser("corrupt", help="write the held-out source scans corrupted as SemanticKITTI-C",
                                  usage="stfbench corrupt [ROOT] OUT [options]")  # fmt: skip
    paths_help = ("a dataset tree whose val split (SemanticKITTI: sequence 08) is corrupted (default: the "
                  "synthetic KITTI-like source's held-out scans of --preset), and the output folder: "
                  "OUT/<corruption>/<severity>/sequences/08, OUT/clean, the manifest")  # fmt: skip
    corrupt.add_argument("paths", nargs="+", metavar="[ROOT] OUT", help=paths_help)
    corrupt.add_argument("--format", default="semantickitti", choices=("semantickitti",),
                         help="ROOT's format (the tree is written in SemanticKITTI's raw ids)")  # fmt: skip
    corrupt.add_argument("--preset", type=PRESET, default="cpu", help="whose held-out synthetic scans (default cpu)")
    corrupt.add_argument("--scans", type=POSITIVE, help="this many scans, evenly spaced (default all)")
    corrupt.add_argument("--seed", type=SEED, default=0, help="random seed (default 0)")
    corrupt.add_argument("--corruptions", help="comma-separated (default: all eight)")
    corrupt.add_argument("--severities", nargs="+", default=["light", "moderate", "heavy"],
                         choices=("light", "moderate", "heavy"), help="default: light moderate heavy")  # fmt: skip
    corrupt.add_argument("--force", action="store_true", help="replace a non-empty output folder")
    corrupt.set_defaults(func=_corrupt)

    rob = commands.add_parser("robustness", help="evaluate the compare study's saved models on a corrupted tree, "
                              "then write the robustness table (mCE, mRR) and its heat map")  # fmt: skip
    rob.add_argument(
        "--tree", type=FOLDER, help="a tree from `stfbench corrupt` (default: the preset's synthetic one, cached)"
    )
    rob.add_argument("--preset", type=PRESET, default="cpu", help="whose runs (default cpu)")
    rob.add_argument("--seeds", nargs="+", type=SEED, default=[0, 1, 2], help="default 0 1 2")
    rob.add_argument("--runs", type=FOLDER, default="results/runs", help="run records folder (default results/runs)")
    rob.add_argument("--data", action="append", default=[], metavar="KIND[:PATH]", help=READ_DATA + "; needs --tree")
    rob.add_argument("--checkpoints", type=FOLDER, default=str(CHECKPOINTS), help="checkpoint folder")
    rob.add_argument(
        "--out", type=FOLDER, default="results/robustness", help="robustness records (default results/robustness)"
    )
    rob.add_argument("--tables", type=FOLDER, help=_output_help("the table goes", "tables"))
    rob.add_argument("--figures", type=FOLDER, help=_output_help("the heat map goes", "figures"))
    rob.add_argument("--no-figures", action="store_true", help="write the table only")
    rob.add_argument("--device", default="cpu", help="cpu or cuda[:N]")
    rob.add_argument("--threads", type=POSITIVE, default=1)
    rob.add_argument("--protocol", default="semantickitti", choices=PROTOCOLS)
    rob.add_argument("--force", action="store_true", help="evaluate again where a complete record exists (a "
                     "record of the same run on another tree lends its levels whose files are unchanged)")  # fmt: skip
    rob.add_argument("--baseline", metavar="METHOD", help="the row CE is measured against (default source_only)")
    rob.set_defaults(func=_robustness)

    table = commands.add_parser("table", help="a table in the paper's layout from run records (runs nothing)")
    table.add_argument("name", choices=(*TABLES, "robustness"),
                       help="compare, weather, ablation, synlidar, bridge, robustness")  # fmt: skip
    table.add_argument("--robustness", type=FOLDER, help="table robustness: its records (default results/robustness)")
    table.add_argument(
        "--tree", help="table robustness: the tree's name or folder (default: the synthetic synthetic-kitti-c)"
    )
    table.add_argument("--seeds", nargs="+", type=SEED, help="table robustness: these seeds (default: the baseline's)")
    table.add_argument("--baseline", metavar="METHOD", help="table robustness: the row CE is measured against "
                       "(default source_only)")  # fmt: skip
    table.add_argument("--runs", type=FOLDER, default="results/runs", help="records folder (default results/runs)")
    table.add_argument("--data", action="append", default=[], metavar="KIND[:PATH]", help=READ_DATA)
    table.add_argument("--preset", type=PRESET, default="cpu", help="whose records (default cpu)")
    table.add_argument("--protocol", default="semantickitti", choices=PROTOCOLS)
    table.add_argument("--format", default="markdown", choices=FORMATS, help="printed format (default markdown)")
    table.add_argument(
        "--out", type=FOLDER, metavar="DIR", help="write NAME.md, .tex, .csv and .json there instead of printing"
    )
    table.add_argument(
        "--figures", type=FOLDER, metavar="DIR", help="also draw the table's figures there (as `study` does)"
    )
    table.add_argument("--readme", metavar="FILE", help="also put the measured table (no paper rows) in FILE's block "
                       "for NAME, between its two marker lines (see stfbench.tables.readme)")  # fmt: skip
    table.add_argument("--skip-unreadable", action="store_true", help=skip_help)
    table.set_defaults(func=_table)

    conf = commands.add_parser("confusion", help="where one class's points went, row by row of a study (runs nothing)")
    conf.add_argument("study", help="the study whose rows are shown: compare, plain_ce, wk, components, synlidar, "
                      "bridge")  # fmt: skip
    conf.add_argument("--class", dest="cls", required=True, metavar="CLASS", help="a class name (road, terrain...)")
    conf.add_argument("--weather", default="all", help="the target scans of one weather (default all)")
    conf.add_argument("--part", default="target", help="target (default), in_domain or clear_target")
    conf.add_argument("--by", default="truth", choices=("truth", "labelled"),
                      help="truth: the labels its true points got (recall first); labelled: what the points "
                      "labelled it truly are (precision first)")  # fmt: skip
    conf.add_argument("--top", type=int, default=3, help="other classes shown by name (default 3; the rest summed)")
    conf.add_argument("--runs", type=FOLDER, default="results/runs", help="records folder (default results/runs)")
    conf.add_argument("--data", action="append", default=[], metavar="KIND[:PATH]", help=READ_DATA)
    conf.add_argument("--preset", type=PRESET, default="cpu", help="whose records (default cpu)")
    conf.add_argument("--format", default="markdown", choices=("markdown", "json"), help="default markdown")
    conf.set_defaults(func=_confusion)

    qual = commands.add_parser("qualitative", help="Figure 5: one street in each weather; truth, source-only, lga")
    qual.add_argument("--out", default="results/figures/qualitative.png", help="PNG file")
    qual.add_argument("--runs", type=FOLDER, default="results/runs", help="records folder (default results/runs)")
    qual.add_argument("--preset", type=PRESET, default="cpu", help="whose models (default cpu)")
    qual.add_argument("--seed", type=SEED, default=0, help="the models of this seed (default 0)")
    qual.add_argument("--street", type=SEED, default=0, help="which synthetic street (default 0)")
    qual.set_defaults(func=_qualitative)

    regress = commands.add_parser("regress", help="rerun the committed regression records and compare every metric")
    regress.add_argument("records", type=FOLDER, nargs="?", default="results/regress", help="default results/regress")
    regress.add_argument("--update", nargs="*", metavar="METHOD",
                         help="rewrite the records of these methods (none named: every registered method)")  # fmt: skip
    regress.add_argument("--jobs", type=POSITIVE, default=2, help="runs in parallel (default 2)")
    regress.set_defaults(func=_regress)

    recipe = commands.add_parser("recipe", help="measure training recipes: learning curves of source_only")
    recipe_commands = recipe.add_subparsers(dest="recipe_command", required=True, metavar="SUBCOMMAND")
    measure = recipe_commands.add_parser("measure", help="train and evaluate candidates (finished ones are kept)")
    measure.add_argument("candidates", nargs="*", help="candidate names (default: all)")
    measure.add_argument("--out", type=FOLDER, default="results/recipe", help="folder of the measurements")
    measure.add_argument("--seed", type=SEED, default=0)
    measure.add_argument("--every", type=POSITIVE, default=200, help="evaluate the weights every N iterations")
    measure.set_defaults(func=_recipe_measure)
    rep = recipe_commands.add_parser("report", help="results/recipe.md and its figure from the measurements")
    rep.add_argument("--out", type=FOLDER, default="results/recipe", help="folder of the measurements")
    rep.add_argument("--markdown", default="results/recipe.md")
    rep.add_argument("--figure", default="results/recipe.png")
    rep.set_defaults(func=_recipe_report)

    bench = commands.add_parser("bench-report", help="results/bench.md from pytest-benchmark's JSON, targets beside")
    bench.add_argument("json", nargs="?", default="results/bench.json")
    bench.add_argument("--out", default="results/bench.md")
    bench.set_defaults(func=_bench_report)

    cache = commands.add_parser("cache", help="list the cached synthetic and corrupted trees; --prune the stale",
                                description="List what the stfbench cache holds (synthetic twins, corrupted trees, "
                                "file digests), each as current (this version opens it), in use, stale (another "
                                "version's code wrote it) or incomplete. While a run of another stfbench version "
                                "shares the cache, keep the default --idle: its trees look stale here.")  # fmt: skip
    cache.add_argument("--prune", action="store_true",
                       help="remove the stale and incomplete entries not in use and idle for --idle hours")  # fmt: skip
    cache.add_argument("--idle", type=HOURS, default=IDLE_HOURS, metavar="HOURS",
                       help="prune only entries last used more than this long ago (default 48: access times "
                       "move once a day under relatime); the listing counts them")  # fmt: skip
    cache.set_defaults(func=_cache)
    commands.add_parser("methods", help="list the registered methods and their parameters").set_defaults(func=_methods)
    commands.add_parser("backbones", help="list the backbones and their parameters").set_defaults(func=_backbones)
    commands.add_parser("presets", help="list the schedules").set_defaults(func=_presets)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    _NOTED.clear()  # each command says its own notes
    try:
        return args.func(args)
    except Interrupted as err:
        print(f"stfbench: {err}", file=sys.stderr)
        return 130
    except StfbenchError as err:
        print(f"stfbench: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("stfbench: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
