"""The studies behind the paper's tables: which runs each needs, how its rows are labelled, what they
are compared against.

=============  ==========================================  ============================  ===============
study          rows                                        source                        paper table
=============  ==========================================  ============================  ===============
``compare``    every registered method (one row each)      synthetic KITTI-like          Table I
``wk``         ``lidarweather``, ``lga`` W x K             synthetic KITTI-like          Table II
``components`` ``lidarweather``, ``lga`` C / L / Drop       synthetic KITTI-like          Table III
``synlidar``   as ``compare``                              synthetic SynLiDAR-like       Table IV
``plain_ce``   ``source_only``, ``lidarweather``, ``lga``  synthetic KITTI-like          (Table I rows)
``bridge``     ``unimix`` without each weather family,     synthetic KITTI-like          (a check)
               ``unimix``, ``source_only``
=============  ==========================================  ============================  ===============

``plain_ce`` reruns three rows of Table I under the papers' plain cross-entropy (the preset with the
change ``plain-ce`` of :data:`stfbench.engine.presets.CHANGES`, records under ``<preset>+plain-ce``):
where the recipe's base loss is class weighted, lga's own class weights (its eq. 4) would otherwise be
neither credited twice nor hidden (issue #12). Its table judges the paper's ordering of the rows it has
(lga > LiDARWeather > Source-only), and ``stfbench table weather`` shows it by weather beside Table I.

``bridge`` asks whether UniMix's gain needs the target's own corruption model: on the synthetic target
its bridge scans come from the very simulator that made the target's weather (:mod:`stfbench_methods.unimix`),
so each of its rows holds one weather family out of the bridge, and the table shows each weather's mIoU
against UniMix's. Where the gain on a weather needs that weather in the bridge, the row without it falls
on that weather's column alone; the Source-only row shows the whole gain there.

The ablations and the bridge average the same three seeds in every row (``common_seeds``): their
LiDARWeather, full-adapter, Source-only and UniMix rows are Table I's runs, which have five.

The target is the STF-like val split. Every study runs on the real datasets too (:meth:`Study.on`;
``stfbench study NAME --data semantickitti:PATH --data semanticstf:PATH``): each real dataset stands in
for its synthetic twin, and the records go to the real kinds' folders. ``compare`` and ``synlidar``
measure differences against ``source_only``, the ablations against ``lidarweather`` (the pipeline the
adapter is added to). Table III has no row with all three components off; its seven rows are the ones below, and
:mod:`stfbench_methods.lga` defines what each combination computes. ``components`` adds one
diagnostic row the paper does not have: lga's loss (class weights and entropy term, eqs. 4-7) on
the SJ branch with no cues (``kappa=0``) and no drop, which separates the loss from the adapter; and two
rows whose drop removes a share that can matter (issue #12: the paper's one 1 m cell per scan removes
well under 1 % of the points): LiDARWeather with 8 m cells, and lga dropping 8 regions of 8 m, then of
16 m (on the ``ci`` preset's 20 exploring steps 8 m cells removed 0.53 % a step, 16 m cells 7.3 %). A last
row takes the released SJ's intensity noise away (``intensity_sigma=0``: its sigma of 1.0 on [0, 1]
intensities saturates most jittered returns, and the range view reads intensity as a channel), to
say how much of what SJ costs a model on its own source comes from that noise.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from .errors import StfbenchError
from .registry import Registry
from .taxonomy import CLASS_NAMES

#: How the tables' titles name each dataset: the synthetic twins as the worlds are called, the real ones.
NAMES = {"synthetic-kitti": "Synthetic KITTI-like", "synthetic-synlidar": "Synthetic SynLiDAR-like",
         "synthetic-stf": "STF-like", "semantickitti": "SemanticKITTI", "synlidar": "SynLiDAR",
         "semanticstf": "SemanticSTF"}  # fmt: skip
THINGS6 = ("car", "bicycle", "motorcycle", "truck", "other-vehicle", "person")  # Tables II and III


@dataclass(frozen=True)
class Row:
    label: str  # as the paper's table labels it
    method: str
    sets: Mapping[str, str] = field(default_factory=dict)
    paper: str | None = None  # the published row it corresponds to, if any
    source: str | None = None  # trained on another source than the study's (a reference row: the Oracle)


@dataclass(frozen=True)
class Study:
    name: str
    title: str
    source: str
    fixed_rows: tuple[Row, ...] | None  # None: one row per registered method (:func:`every_method`)
    baseline: str  # label of the row differences are measured against
    columns: tuple[str, ...]  # class names shown per row (mIoU always averages all 19)
    paper: str | None  # the file under stfbench/tables/paper/ with the published rows, if any
    target: str = "synthetic-stf"
    ordering: tuple[str, ...] = ()  # labels in the order the paper's numbers rank them, best first (those of
    # other studies' rows are passed over: plain_ce has no Dropout row)
    #: the seeds ``stfbench study`` runs when none are given: those of the committed cpu study (five for
    #: Table I; three for the ablation rows and the SynLiDAR-like study, the machine's budget), so that
    #: regenerating a committed table never starts runs it does not have
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    #: reference rows, run with the study and shown apart, never a baseline for a difference (issue #12)
    references: tuple[Row, ...] = ()
    #: a named recipe change for every row (:data:`stfbench.engine.presets.CHANGES`; records under
    #: ``<preset>+<change>``)
    schedule: str | None = None
    #: the table reads only ``seeds``' records, so that every row averages the same seeds (a row whose
    #: method has more, from another study, would otherwise average those too)
    common_seeds: bool = False

    @property
    def rows(self) -> tuple[Row, ...]:
        return every_method() if self.fixed_rows is None else self.fixed_rows

    def preset(self, base: str) -> str:
        """The preset this study's runs use when the study is run with ``base``."""
        from .engine.presets import derived

        return base if self.schedule is None else derived(base, self.schedule)

    @property
    def reads(self) -> frozenset[str]:
        """The kinds of data this study's runs read: its source, its target, a row's own source (rows of
        :func:`every_method` train on the study's source)."""
        rows = (*(self.fixed_rows or ()), *self.references)
        return frozenset((self.source, self.target, *(r.source for r in rows if r.source)))

    def on(self, real: Collection[str] = ()) -> Study:
        """This study with the real datasets ``real`` (kinds: ``semantickitti``, ``semanticstf``,
        ``synlidar``) in place of their synthetic twins wherever it reads one: its source, its target and
        the source of a row trained elsewhere (the Oracle, on the STF-like train split, then trains on
        SemanticSTF's). A study reads no dataset it is not given; the others stay synthetic. The title
        and the labels that name a swapped dataset name the real one (:data:`NAMES`)."""
        from .datasets import DATASETS

        twin = {DATASETS[kind].synthetic: kind for kind in real}
        if not twin.keys() & self.reads:
            return self

        def swap(kind: str | None) -> str | None:
            return twin.get(kind, kind)

        def named(text: str) -> str:
            for old, new in twin.items():
                text = text.replace(NAMES.get(old, old), NAMES.get(new, new))
            return text

        rows = None if self.fixed_rows is None else tuple(replace(r, source=swap(r.source)) for r in self.fixed_rows)
        references = tuple(replace(r, label=named(r.label), source=swap(r.source)) for r in self.references)
        return replace(self, title=named(self.title), source=swap(self.source), target=swap(self.target),
                       fixed_rows=rows, references=references)  # fmt: skip


def every_method() -> tuple[Row, ...]:
    """A row per registered method, in registration order, labelled as the method says (``Method.label``):
    a method added in one file gets its row in Tables I and IV without an edit here."""
    from .methods import METHODS

    return tuple(Row(cls.label or name, name, paper=cls.paper_row) for name, cls in METHODS.items())


#: Trained on the STF-like train split with its labels: not source-only (the paper's Table I has one).
ORACLE = Row("Oracle (STF-like train split, labelled)", "source_only", paper="Oracle", source="synthetic-stf")

#: The ordering the paper's Tables I and IV report (39.2 > 35.8 > 25.7 > 24.4; 22.1 > 19.6 > 15.2 > 15.0).
ORDERING = ("Ours (lga)", "LiDARWeather", "Dropout", "Source-only")


def _cld(c: bool, local: bool, drop: bool) -> Row:
    sets = {k: "false" for k, on in (("circular", c), ("local", local), ("drop", drop)) if not on}
    mark = lambda on: "✓" if on else "✗"  # noqa: E731
    label = f"C {mark(c)} L {mark(local)} Drop {mark(drop)}"
    return Row(label, "lga", sets, paper=label)


STUDIES: Registry[Study] = Registry.of(
    "study",
    (
        Study("compare", "Synthetic KITTI-like -> STF-like (Table I layout)", "synthetic-kitti",
              None, "Source-only", CLASS_NAMES, "table1", ordering=ORDERING, references=(ORACLE,)),
        Study("wk", "Window W and neighbours K of the adapter (Table II layout)", "synthetic-kitti", (
            Row("LiDARWeather", "lidarweather", paper="LiDARWeather"),
            Row("NTN", "ntn", paper="No Thing, Nothing"),  # Table I's runs: none trained for this table
            Row("Ours (W=256, K=8)", "lga", {"k": "8"}, paper="Ours (W=256, K=8)"),
            Row("Ours (W=256, K=16)", "lga", {}, paper="Ours (W=256, K=16)"),
            Row("Ours (W=512, K=8)", "lga", {"window": "512", "k": "8"}, paper="Ours (W=512, K=8)"),
            Row("Ours (W=512, K=16)", "lga", {"window": "512"}, paper="Ours (W=512, K=16)"),
        ), "LiDARWeather", THINGS6, "table2", seeds=(0, 1, 2), common_seeds=True),
        Study("components", "Components: circular padding C, local window L, Drop (Table III layout)",
              "synthetic-kitti", (
            Row("LiDARWeather", "lidarweather"),
            Row("SJ + lga's loss only (not in the paper)", "lga", {"drop": "false", "kappa": "0"}),
            _cld(True, False, False), _cld(False, True, False), _cld(True, True, False),
            _cld(True, False, True), _cld(False, True, True), _cld(False, False, True), _cld(True, True, True),
            Row("LiDARWeather, 8 m regions (not in the paper)", "lidarweather", {"region": "8"}),
            Row("C ✓ L ✓ Drop ✓, 8 regions of 8 m (not in the paper)", "lga", {"drops": "8", "region": "8"}),
            Row("C ✓ L ✓ Drop ✓, 8 regions of 16 m (not in the paper)", "lga", {"drops": "8", "region": "16"}),
            Row("LiDARWeather, SJ without intensity noise (not in the paper)", "lidarweather",
                {"intensity_sigma": "0"}),
        ), "LiDARWeather", THINGS6, "table3", seeds=(0, 1, 2), common_seeds=True),
        Study("synlidar", "Synthetic SynLiDAR-like -> STF-like (Table IV layout)", "synthetic-synlidar",
              None, "Source-only", CLASS_NAMES, "table4", ordering=ORDERING, seeds=(0, 1, 2),
              references=(ORACLE,)),
        Study("plain_ce", "Table I rows under the papers' plain cross-entropy", "synthetic-kitti", (
            Row("Source-only", "source_only"), Row("LiDARWeather", "lidarweather"), Row("Ours (lga)", "lga"),
        ), "Source-only", CLASS_NAMES, None, ordering=ORDERING, seeds=(0, 1, 2), schedule="plain-ce"),
        Study("bridge", "UniMix with one weather family held out of its bridge (not in the paper)",
              "synthetic-kitti", (
            Row("Source-only", "source_only"), Row("UniMix", "unimix"),
            *(Row(f"UniMix (bridge without {w})", "unimix", {"without": w}) for w in ("fog", "rain", "snow")),
        ), "UniMix", CLASS_NAMES, None, seeds=(0, 1, 2), common_seeds=True),
    )
)  # fmt: skip


def parse_data(texts: Sequence[str], need_path: bool = True) -> dict[str, Path | None]:
    """``--data`` (given once per dataset): each real dataset a study reads in place of its synthetic twin,
    ``KIND:PATH`` -> ``{kind: folder}``. A command that only reads records (``table``, ``confusion``,
    ``robustness``) needs the kind alone (``need_path=False``: a path given is checked all the same)."""
    from .datasets import DATASETS
    from .engine.data import kinds, parse_spec

    read = {kind for s in STUDIES.values() for kind in s.reads}
    offered = [kind for kind, cls in DATASETS.items() if cls.synthetic in read]
    out: dict[str, Path | None] = {}
    for text in texts:
        kind, sep, _ = text.partition(":")
        if kind not in offered:
            twin = kinds().get(kind, (None, False))[1]
            what = "a synthetic twin (the studies' default)" if twin else "not a dataset a study reads"
            raise StfbenchError(f"--data {text!r}: {kind} is {what}; --data takes one of "
                                f"{', '.join(f'{k}:PATH' for k in offered)}")  # fmt: skip
        if kind in out:
            raise StfbenchError(f"--data {text!r}: {kind} is given twice")
        out[kind] = parse_spec(text, "data").path if sep or need_path else None
    return out


def data_flags(real: Collection[str]) -> str:
    """`` --data KIND:PATH`` for each kind of ``real``: what a message tells a user to add."""
    return "".join(f" --data {kind}:PATH" for kind in sorted(real))


def check_data(studies: Sequence[Study], real: Collection[str], preset: str) -> None:
    """Refuse, before any run, a ``--data`` that none of ``studies`` reads, and a preset that trains or
    evaluates whole datasets where a study would read a synthetic twin (``paper``: ``study all`` given
    SemanticKITTI and SemanticSTF would otherwise stop at Table IV, days in, for want of SynLiDAR)."""
    from .datasets import DATASETS
    from .engine.presets import get_preset

    read = {kind for s in studies for kind in s.reads}
    unread = sorted(kind for kind in real if DATASETS[kind].synthetic not in read)
    if unread:
        raise StfbenchError(f"--data {unread[0]}: none of the studies asked for ({', '.join(s.name for s in studies)}) "
                            f"reads it; they read {', '.join(sorted(read))}")  # fmt: skip
    p = get_preset(preset)
    if p.source_scans is None or p.target_scans is None:
        twins = sorted(kind for s in studies for kind in s.on(real).reads if kind.startswith("synthetic"))
        if twins:
            wanted = sorted({kind for kind, cls in DATASETS.items() if cls.synthetic in twins})
            raise StfbenchError(f"preset {preset} reads whole datasets, and the studies would read {twins[0]}: "
                                f"give{data_flags(wanted)}")  # fmt: skip


def needed(tables: list[str]) -> tuple[list[Study], list[str]]:
    """The studies the named tables (``all``: every one) need, each once, and the tables to write: the
    named ones, and the per-weather table with ``compare`` (it is made from the same runs)."""
    from .tables import TABLES

    names = list(TABLES) if "all" in tables else [TABLES.get(n).name for n in tables]
    if "compare" in names and "weather" not in names:
        names.append("weather")
    studies = dict.fromkeys(s for n in names for s in TABLES.get(n).studies)
    return [STUDIES[s] for s in studies], [n for n in TABLES if n in names]


def requests(
    study: Study, preset: str, seeds: list[int] | None, paths: Mapping[str, Path] | None = None, **options
) -> list:
    """The :class:`~stfbench.engine.run.Request` s that run every row of ``study`` and its reference rows
    over ``seeds`` (default: the study's own), one per source. ``paths`` holds the folder of each real
    dataset the study reads (``study.on(paths)``); ``options`` as a request's (``runs_dir``, ``jobs``,
    ``force``, ``device``, ``threads``, ``checkpoints``)."""
    from .engine.run import Request

    paths = dict(paths or {})
    study = study.on(paths)
    spec = lambda kind: f"{kind}:{paths[kind]}" if kind in paths else kind  # noqa: E731
    by_source: dict[str, list[tuple[str, dict[str, str]]]] = {}
    for r in (*study.rows, *study.references):
        by_source.setdefault(r.source or study.source, []).append((r.method, dict(r.sets)))
    preset, seeds = study.preset(preset), list(seeds or study.seeds)
    return [Request(methods=[], variants=variants, seeds=seeds, preset=preset, source=spec(source),
                    target=spec(study.target), **options) for source, variants in by_source.items()]  # fmt: skip
