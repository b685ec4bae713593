"""Every row of every study trains: its method with its parameters, from its own source, under its
study's schedule. A row that cannot (a method that assumes the KITTI-like sensor, a parameter a backbone
refuses) would otherwise be found hours into the committed study, when its turn comes."""

from __future__ import annotations

import pytest

from stfbench.engine import presets
from stfbench.engine.run import run
from stfbench.studies import STUDIES, requests

SMOKE = presets.Preset("smoke", "every study row, two steps", 4, 1, 1, batch_size=2, iterations=2,
                       checkpoint_every=2, backbone_params={"width": 64, "channels": 2})  # fmt: skip


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """``(study, source, variant) -> error or None`` for every run of every study, seed 0."""
    root = tmp_path_factory.mktemp("studies")
    out = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("STFBENCH_CACHE", str(root / "cache"))
        mp.setitem(presets.PRESETS, "smoke", SMOKE)
        for study in STUDIES.values():
            for request in requests(study, "smoke", [0], runs_dir=root / "runs", checkpoints=root / "ck"):
                for job, _, err in run(request):
                    out[study.name, job.config["source"], job.config["variant"]] = err
    return out


@pytest.mark.parametrize("name", list(STUDIES))
def test_every_row_of_every_study_trains_from_its_own_source(trained, name):
    study = STUDIES[name]
    mine = {(source, variant): err for (s, source, variant), err in trained.items() if s == name}
    assert len(mine) == len(study.rows) + len(study.references)  # one run per row: none missing, none twice
    assert {source for source, _ in mine} == {r.source or study.source for r in (*study.rows, *study.references)}
    failed = {key: str(err) for key, err in mine.items() if err is not None}
    assert not failed
