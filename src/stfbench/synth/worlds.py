"""The three synthetic domains, written as complete dataset trees in the real formats.

=================  ===========  ==========  ======================================================
domain             sensor       style       tree
=================  ===========  ==========  ======================================================
``semantickitti``  ``hdl64e``   ``kitti``   ``sequences/00`` (train) and ``sequences/08`` (val, a
                                            fifth of the scans), uint32 labels with instance ids
``synlidar``       ``synlidar`` ``synlidar``  ``XX/velodyne``, ``XX/labels``, 100 scans a sequence;
                                            SynLiDAR's 32-class raw ids; held-out scans from 50
``semanticstf``    ``hdl64-s3d`` ``stf``    ``train/val/test`` with weather lists; half the scans in
                                            val (the evaluated split), a quarter each in train and
                                            test; weathers assigned round-robin within each split
=================  ===========  ==========  ======================================================

Scan ``j`` of split ``s`` has its own random stream ``SeedSequence([seed, domain, k])`` with
``k = SPLIT_OFFSET[s] + j``: the same arguments give byte-identical files, scan ``j`` of a split does not
depend on how many scans the tree holds or on the other splits' sizes, and no two splits share a scene.
So a domain's synthetic twin is one world, whichever role reads it: the held-out scans of a source tree
are the first scans of a target tree of that split, and an STF-like train split (the Oracle's) never
holds a street of the val split. A tree is
written into a temporary folder beside ``out`` and renamed into place when complete, so an interrupted
run leaves nothing half-written; an ``out`` that already holds files is refused unless ``force``, and
even then unless it is a tree ``stfbench synth`` wrote (it holds :data:`MARK`): ``--force`` never deletes
a dataset or anyone's other files.

Adverse-weather severities are drawn per scan from :data:`~stfbench.synth.weather.WEATHER_MODELS`
(or fixed with ``severity``); the weather list records each scan's weather, and ``severities.csv``
beside it records the drawn severity of each scan (SemanticSTF has no such file; readers ignore it).
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Iterable, Mapping
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ..datasets import SemanticKITTI, SemanticSTF, SynLiDAR
from ..errors import StfbenchError
from ..formats import AtomicTree, write_bytes_atomic
from ..scan import Scan
from ..taxonomy import SEMANTICSTF_INVALID, WEATHERS, get_label_map
from .raycast import Sweep, sweep
from .scene import make_scene
from .sensors import Sensor, get_sensor
from .weather import get_weather

Progress = Callable[[int, int], None] | None

DOMAINS: Mapping[str, tuple[str, str]] = {  # domain -> (default sensor, scene style)
    "semantickitti": ("hdl64e", "kitti"),
    "synlidar": ("synlidar", "synlidar"),
    "semanticstf": ("hdl64-s3d", "stf"),
}
MAX_SCANS = 100_000
#: Where each split's scan streams start (above MAX_SCANS apart, so splits never share a stream).
SPLIT_OFFSET: Mapping[str, int] = {"train": 0, "val": 1 << 20, "test": 2 << 20}


def _kitti_to_synlidar() -> np.ndarray:
    lut = np.zeros(260, np.uint32)
    for raw, syn in {
        10: 1, 252: 1, 18: 3, 258: 3, 13: 4, 257: 4, 20: 7, 259: 7, 11: 5, 15: 6, 30: 13, 254: 13, 31: 16,
        253: 16, 32: 17, 255: 17, 40: 8, 60: 8, 44: 10, 48: 9, 49: 11, 50: 18, 51: 26, 52: 19, 70: 20, 71: 21,
        72: 22, 80: 24, 81: 23, 99: 27,
    }.items():  # fmt: skip
        lut[raw] = syn
    return lut


_TO_SYNLIDAR = _kitti_to_synlidar()
_KITTI = get_label_map("semantickitti")


def synlidar_labels(raw: np.ndarray, instance: np.ndarray) -> np.ndarray:
    """SynLiDAR raw ids for the grammar's SemanticKITTI ids; persons are female, male or kid and one car
    in six is a pick-up (decided by the instance id, so a whole object has one class)."""
    out = _TO_SYNLIDAR[raw]
    person = out == 13
    out[person] = (12, 13, 14)[0] + instance[person] % 3
    pickup = (out == 1) & (instance % 6 == 0)
    out[pickup] = 2
    return out


def semanticstf_labels(raw: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """SemanticSTF raw ids: the official train id + 1 (0 where ignored) and 20 for weather points."""
    train = _KITTI.apply(raw).astype(np.int32)
    out = np.where(train == 255, 0, train + 1).astype(np.int32)
    out[noise] = SEMANTICSTF_INVALID
    return out


def scan_rng(seed: int, domain: str, k: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(domain.encode()), k]))


def simulate(domain: str, seed: int, k: int, sensor: Sensor | None = None) -> tuple[Sweep, str]:
    """The clear-weather sweep of scan ``k`` of a domain, and its layout."""
    sensor_name, style = DOMAINS[domain]
    rng = scan_rng(seed, domain, k)
    scene = make_scene(rng, style)
    return sweep(scene, sensor or get_sensor(sensor_name), rng), scene.layout


def _check_count(scans: int) -> None:
    if not isinstance(scans, int) or scans < 1 or scans > MAX_SCANS:
        raise StfbenchError(f"--scans must be a whole number from 1 to {MAX_SCANS}, got {scans}")


def _sensor(domain: str, name: str | None) -> Sensor:
    return get_sensor(name or DOMAINS[domain][0])


def _split_sizes(scans: int, splits: Mapping[str, int] | None, default: Mapping[str, int]) -> dict[str, int]:
    """``splits`` (or ``default``) checked: counts of the default's splits, adding up to ``scans``."""
    sizes = dict(default if splits is None else splits)
    bad = set(sizes) - set(default)
    if bad:
        raise StfbenchError(f"split {sorted(bad)[0]!r} (--split): this synthetic world writes the splits "
                            f"{', '.join(default)}")  # fmt: skip
    if any(not isinstance(v, int) or v < 0 for v in sizes.values()) or sum(sizes.values()) != scans:
        raise StfbenchError(
            f"split sizes {dict(sizes)} must be non-negative {'/'.join(default)} counts adding up to {scans}"
        )
    return {split: sizes.get(split, 0) for split in default}


#: The file that marks a tree ``stfbench synth`` wrote: ``--force`` replaces such a tree, never another folder.
MARK = ".stfbench-synthetic"


@contextmanager
def _tree(out: str | Path, force: bool):
    """:class:`~stfbench.formats.AtomicTree` of a synthetic tree, marked with :data:`MARK`."""
    with AtomicTree(out, force, owner=MARK) as tmp:
        yield tmp
        (tmp / MARK).write_text("written by stfbench synth; `stfbench synth ... --force` may replace this tree\n")


def write_semantickitti(
    out: str | Path, scans: int, seed: int = 0, *, splits: Mapping[str, int] | None = None,
    sensor: str | None = None, force: bool = False, progress: Progress = None,
) -> Path:  # fmt: skip
    """A KITTI-like SemanticKITTI tree: ``scans`` scans, the last ``splits["val"]`` (default: a fifth, at
    least one if two or more) in the val sequence 08."""
    _check_count(scans)
    dev = _sensor("semantickitti", sensor)
    n_val = max(1, scans // 5) if scans >= 2 else 0
    n_val = _split_sizes(scans, splits, {"train": scans - n_val, "val": n_val})["val"]
    with _tree(out, force) as tmp:
        for k in range(scans):
            split, seq, frame = ("val", "08", k - (scans - n_val)) if k >= scans - n_val else ("train", "00", k)
            s, _ = simulate("semantickitti", seed, SPLIT_OFFSET[split] + frame, dev)
            SemanticKITTI.write(tmp, Scan(s.points, raw_labels=s.raw.astype(np.uint32),
                                          instance=s.instance, scan_id=f"{seq}/{frame:06d}"))  # fmt: skip
            if progress:
                progress(k + 1, scans)
    return Path(out)


def write_synlidar(
    out: str | Path, scans: int, seed: int = 0, *, splits: Mapping[str, int] | None = None,
    sensor: str | None = None, force: bool = False, progress: Progress = None,
) -> Path:  # fmt: skip
    """A SynLiDAR-like tree: sequences of 100 scans with SynLiDAR raw ids from 00; the last
    ``splits["val"]`` (held out; default none) in sequences from 50 (SynLiDAR's own are 00-12)."""
    _check_count(scans)
    val_scans = _split_sizes(scans, splits, {"train": scans, "val": 0})["val"]
    if val_scans > 5000:
        raise StfbenchError(f"at most 5000 held-out SynLiDAR-like scans (sequences 50-99), got {val_scans}")
    dev = _sensor("synlidar", sensor)
    with _tree(out, force) as tmp:
        for k in range(scans):
            split, j, first = ("val", k - (scans - val_scans), 50) if k >= scans - val_scans else ("train", k, 0)
            s, _ = simulate("synlidar", seed, SPLIT_OFFSET[split] + j, dev)
            raw = synlidar_labels(s.raw.astype(np.uint32), s.instance)
            SynLiDAR.write(tmp, Scan(s.points, raw_labels=raw, scan_id=f"{first + j // 100:02d}/{j % 100:06d}"))
            if progress:
                progress(k + 1, scans)
    return Path(out)


def stf_splits(scans: int, sizes: Mapping[str, int] | None = None) -> list[tuple[str, int]]:
    """``(split, index within split)`` of each scan: val first, then test, then train; by default half
    (rounded up) val and a quarter each test and train, or the given split ``sizes``."""
    n_val = (scans + 1) // 2
    n_test = (scans - n_val + 1) // 2
    sizes = _split_sizes(scans, sizes, {"val": n_val, "test": n_test, "train": scans - n_val - n_test})
    return [(split, j) for split, n in sizes.items() for j in range(n)]


def write_semanticstf(
    out: str | Path, scans: int, seed: int = 0, *, weathers: Iterable[str] = WEATHERS,
    severity: Mapping[str, float] | None = None, splits: Mapping[str, int] | None = None,
    sensor: str | None = None, force: bool = False, progress: Progress = None,
) -> Path:  # fmt: skip
    """An STF-like SemanticSTF tree: clear sweeps passed through the weathers, round-robin per split."""
    _check_count(scans)
    weathers = tuple(weathers)
    if not weathers:
        raise StfbenchError("--weathers needs at least one of " + ", ".join(WEATHERS))
    specs = {w: get_weather(w) for w in weathers}
    fixed = {w: get_weather(w).check(v) for w, v in (severity or {}).items()}
    dev = _sensor("semanticstf", sensor)
    with _tree(out, force) as tmp:
        lists: dict[str, dict[str, str]] = {split: {} for split in SemanticSTF.SPLITS}
        log = ["scan,weather,severity,layout,points,dropped,replaced,created"]
        for n, (split, j) in enumerate(stf_splits(scans, splits)):
            weather = weathers[j % len(weathers)]
            k = SPLIT_OFFSET[split] + j
            clear, layout = simulate("semanticstf", seed, k, dev)
            rng = scan_rng(seed, "semanticstf-weather", k)
            value = fixed.get(weather, specs[weather].draw(rng))
            res = specs[weather](clear, value, rng)
            s = res.sweep
            stem = f"synth_{seed:04d}_{j:05d}"
            raw = semanticstf_labels(s.raw, res.noise)
            SemanticSTF.write(tmp, Scan(s.points, raw_labels=raw, ring=s.ring, weather=weather,
                                        scan_id=f"{split}/{stem}"))  # fmt: skip
            lists[split][stem] = weather
            log.append(f"{split}/{stem},{weather},{value:.6g},{layout},{len(s.points)},{res.dropped},"
                       f"{res.replaced},{res.created}")  # fmt: skip
            if progress:
                progress(n + 1, scans)
        for split, weather_of in lists.items():
            (tmp / split / "velodyne").mkdir(parents=True, exist_ok=True)
            (tmp / split / "labels").mkdir(parents=True, exist_ok=True)
            SemanticSTF.write_weather_list(tmp, split, weather_of)
        write_bytes_atomic(tmp / "severities.csv", ("\n".join(log) + "\n").encode())
    return Path(out)


def write_stf_clear(
    out: str | Path, scans: int, seed: int = 0, *, splits: Mapping[str, int] | None = None,
    sensor: str | None = None, force: bool = False, progress: Progress = None,
) -> Path:  # fmt: skip
    """The *clear target*: the first ``scans`` scans of the STF-like val split exactly as the sensor saw
    them before the weather (the same streams, so scan ``j`` is the same street, with the same points
    where the weather left them), as a SemanticKITTI tree (``sequences/08``, SemanticKITTI raw ids):
    what separates the sensor-and-world gap from the weather gap."""
    _check_count(scans)
    _split_sizes(scans, splits, {"val": scans})
    dev = _sensor("semanticstf", sensor)
    with _tree(out, force) as tmp:
        for j in range(scans):
            clear, _ = simulate("semanticstf", seed, SPLIT_OFFSET["val"] + j, dev)
            SemanticKITTI.write(tmp, Scan(clear.points, raw_labels=clear.raw.astype(np.uint32),
                                          instance=clear.instance, scan_id=f"08/{j:06d}"))  # fmt: skip
            if progress:
                progress(j + 1, scans)
    return Path(out)


WRITERS: Mapping[str, Callable[..., Path]] = {
    "semantickitti": write_semantickitti,
    "synlidar": write_synlidar,
    "semanticstf": write_semanticstf,
    "semanticstf-clear": write_stf_clear,
}


def weather_series(seed: int = 0, layout: str | None = None) -> tuple[Scan, list[tuple[str, str, Scan]]]:
    """One street: its KITTI-like clear scan, and its STF-like scan in each weather with the severity in
    the middle of the weather's range, as ``(weather, description, scan)`` with SemanticKITTI train ids."""
    rng = scan_rng(seed, "preview", 0)
    scene = make_scene(rng, "kitti", layout)
    source = sweep(scene, get_sensor("hdl64e"), rng)
    clear = sweep(scene, get_sensor("hdl64-s3d"), rng)
    stf = get_label_map("semanticstf")
    out = []
    for weather in WEATHERS:
        spec = get_weather(weather)
        value = (spec.low + spec.high) / 2
        res = spec(clear, value, scan_rng(seed, weather, 0))
        labels = stf.apply(semanticstf_labels(res.sweep.raw, res.noise))
        out.append((weather, f"{spec.parameter.split(',')[0]} {value:g}",
                    Scan(res.sweep.points, labels, scan_id=f"{scene.layout}/{weather}", weather=weather)))  # fmt: skip
    return Scan(source.points, _KITTI.apply(source.raw), scan_id=f"{scene.layout}/source"), out


def preview(out: str | Path, seed: int = 0, layout: str | None = None) -> Path:
    """A picture of one street: the KITTI-like clear scan beside the STF-like scan in each weather
    (severity in the middle of each weather's range), labels in the SemanticKITTI palette."""
    from ..viz import render_row

    source, series = weather_series(seed, layout)
    scans = [source] + [scan for _, _, scan in series]
    titles = [f"KITTI-like, clear ({source.scan_id.split('/')[0]})"]
    titles += [f"STF-like, {w.replace('_', ' ')} ({what})" for w, what, _ in series]
    return render_row(scans, titles, out)
