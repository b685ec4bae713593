"""Registered methods: augmentations keep labels with their points, and every method trains."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from methods_helpers import identified_scan  # noqa: E402  (tests/methods_helpers.py)

from stfbench.engine import presets
from stfbench.engine.run import Request, run
from stfbench.errors import StfbenchError
from stfbench.methods import METHODS, get_method, method_params
from stfbench.scan import Scan
from stfbench.taxonomy import IGNORE, THINGS, WEATHERS


def build(name, **params):
    from stfbench.methods import MethodContext

    return get_method(name)(method_params(name, params), MethodContext(100, 2, 8))


def check_aligned(out: Scan, originals: list[Scan]):
    """Every output point carries its origin's id (raw label) and its origin's train label."""
    ids = out.raw_labels.astype(np.int64)
    table = np.concatenate([o.labels for o in originals])
    assert np.array_equal(out.labels, table[ids])


@pytest.mark.parametrize("name", ["perturbation", "polarmix"])
def test_augmentations_keep_labels_aligned(name):
    rng = np.random.default_rng(0)
    a, b = identified_scan(rng, 3000, 0), identified_scan(rng, 2000, 3000)
    method = build(name)
    for k in range(20):
        out = method.augment(a, np.random.default_rng(k), [b])
        check_aligned(out, [a, b])
        assert out.points.dtype == np.float32 and len(out.labels) == len(out)


def test_perturbation_stays_within_its_ranges():
    rng = np.random.default_rng(1)
    a = identified_scan(rng, 5000, 0)
    out = build("perturbation", prob=1.0).augment(a, np.random.default_rng(3), [a])
    ids = out.raw_labels.astype(np.int64)
    assert 0.8 * len(a) * 0.95 <= len(out) <= len(a)
    assert np.abs(out.xyz - a.xyz[ids]).max() <= 0.05 + 1e-6
    assert 0.005 < np.std(out.xyz - a.xyz[ids]) < 0.03  # jittered, not left where they were
    assert 0.0 <= out.intensity.min() and out.intensity.max() <= 1.0
    assert np.abs(out.intensity - a.intensity[ids]).mean() > 0.01


def test_polarmix_swaps_half_the_scene_and_pastes_rotated_instances():
    from stfbench_methods.polarmix import rotate_paste, swap_sector

    rng = np.random.default_rng(2)
    a, b = identified_scan(rng, 4000, 0), identified_scan(rng, 4000, 4000)
    swapped = swap_sector(a, b, start=-np.pi / 2)
    from_b = swapped.raw_labels >= 4000
    az = -np.arctan2(swapped.xyz[:, 1], swapped.xyz[:, 0])
    inside = np.mod(az + np.pi / 2, 2 * np.pi) < np.pi
    assert np.array_equal(from_b, inside)  # the sector comes from b, the rest from a
    assert 0.4 < from_b.mean() < 0.6
    pasted = rotate_paste(a, b, [1.0, 2.5])
    n_things = int(np.isin(b.labels, THINGS).sum())
    assert len(pasted) == len(a) + 2 * n_things
    extra = pasted.subset(np.arange(len(a), len(pasted)))
    assert np.isin(extra.labels, THINGS).all()
    r_before = np.hypot(*b.xyz[extra.raw_labels.astype(np.int64) - 4000, :2].T)
    np.testing.assert_allclose(np.hypot(*extra.xyz[:, :2].T), r_before, rtol=1e-5)  # rotations keep range
    counts_before = np.bincount(
        np.concatenate([a.labels, b.labels[np.isin(b.labels, THINGS)].repeat(2)]), minlength=256
    )
    assert np.array_equal(np.bincount(pasted.labels, minlength=256), counts_before)


def test_dropout_only_asks_for_the_backbones_training_dropout():
    dropout = get_method("dropout")
    assert dropout.backbone_options(method_params("dropout", {})) == {"dropout": 0.2}
    assert dropout.backbone_options(method_params("dropout", {"p": "0.5"})) == {"dropout": 0.5}


TRAIN = presets.Preset("methods", "method smoke runs", 6, 4, 0, batch_size=2, iterations=12, checkpoint_every=100,
                       lr=0.05, backbone_params={"width": 256, "channels": 4})  # fmt: skip


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("methods")
    old = os.environ.get("STFBENCH_CACHE")
    os.environ["STFBENCH_CACHE"] = str(root / "cache")
    presets.PRESETS.register(TRAIN)
    try:
        req = Request(methods=list(METHODS), seeds=[0], preset="methods", runs_dir=root / "runs",
                      checkpoints=root / "ck")  # fmt: skip
        yield {job.config["method"]: (record, err) for job, record, err in run(req)}
    finally:
        del presets.PRESETS["methods"]
        if old is None:
            del os.environ["STFBENCH_CACHE"]
        else:
            os.environ["STFBENCH_CACHE"] = old


@pytest.mark.parametrize("name", list(METHODS))
def test_every_method_trains_with_decreasing_loss(trained, name):
    record, err = trained[name]
    assert err is None, err
    curve = [c["loss"] for c in record["training"]["curve"]]
    assert np.mean(curve[-4:]) < np.mean(curve[:4]), curve
    assert record["metrics"]["semantickitti"]["all"]["miou"] > 0


def test_ignore_points_never_become_labelled():
    rng = np.random.default_rng(4)
    a = identified_scan(rng, 2000, 0, ignore_share=0.3)
    for name in ("perturbation", "polarmix"):
        out = build(name).augment(a, np.random.default_rng(0), [a])
        origin = out.raw_labels.astype(np.int64) % 2000
        assert (out.labels[a.labels[origin] == IGNORE] == IGNORE).all()


def test_pointdr_randomized_view_adds_ignored_noise_and_keeps_labels():
    from stfbench.augment import pointdr_view as randomize

    rng = np.random.default_rng(5)
    a = identified_scan(rng, 3000, 0, ignore_share=0.0)
    sizes = []
    for k in range(12):
        out, dropped = randomize(a, np.random.default_rng(k), 2000, False)
        real = out.raw_labels.astype(np.int64) > 0
        noise = ~real & (out.labels == IGNORE)
        assert dropped == pytest.approx(1 - (len(out) - noise.sum()) / len(a))  # the share it reports
        assert np.array_equal(out.labels[real], a.labels[out.raw_labels[real].astype(np.int64)])
        r_out = np.linalg.norm(out.xyz[real], axis=1)
        r_in = np.linalg.norm(a.xyz[out.raw_labels[real].astype(np.int64)], axis=1)
        assert np.all(np.abs(r_out / r_in - 1) <= 0.05 + 1e-6)  # rotation, flips, scale 0.95-1.05
        sizes.append((real.sum(), noise.sum()))
    assert any(n > 0 for _, n in sizes) and any(n == 0 for _, n in sizes)  # noise with p = 0.5
    assert all(n <= 2000 for _, n in sizes) and any(r < 3000 * 0.999 for r, _ in sizes)  # drop with p = 0.5


def test_pointdr_bank_starts_at_the_first_prototypes_then_moves_slowly():
    import torch

    method = build("pointdr")
    head = method.head
    protos = torch.nn.functional.normalize(torch.randn(19, 128), dim=1)
    present = torch.zeros(19, dtype=torch.bool)
    present[:3] = True
    method._prototypes = (protos, present)
    method.after_step(None, {})
    assert torch.equal(head.bank[:3], protos[:3]) and head.bank[3:].abs().sum() == 0
    method._prototypes = (-protos, present)
    method.after_step(None, {})
    torch.testing.assert_close(head.bank[:3], 0.99 * protos[:3] - 0.01 * protos[:3])


# --- Selective Jittering and learned point drop -----------------------------------------------------------


def test_selective_jitter_keeps_labels_and_mixes_what_it_says():
    from stfbench import augment as A

    rng = np.random.default_rng(6)
    a, b = identified_scan(rng, 4000, 0), identified_scan(rng, 4000, 4000)
    out = A.depth_selective_jitter(a, b, np.random.default_rng(1), intensity_sigma=0.0)
    check_aligned(out, [a, b])
    from_b = out.raw_labels >= 4000
    assert 0.2 < from_b.mean() < 0.8  # bands alternate between the two scans
    pitch = np.degrees(A.pitch(out.xyz))
    order = np.argsort(pitch)
    assert (np.diff(from_b[order].astype(int)) != 0).sum() >= 4  # several band boundaries along the pitch
    asj = A.angle_selective_jitter(a, np.random.default_rng(3), intensity_sigma=0.0)
    check_aligned(asj, [a])
    assert abs(len(asj) - len(a)) < 0.1 * len(a)
    full = A.selective_jitter(a, np.random.default_rng(2), [b], intensity_sigma=1.0)
    check_aligned(full, [a, b])


def test_released_sj_intensity_noise_saturates():
    from stfbench import augment as A

    a = identified_scan(np.random.default_rng(7), 5000, 0)
    a.points[:, 3] = 0.3
    noisy = A.intensity_noise(a, np.random.default_rng(0), 1.0)
    at_bound = np.mean((noisy.intensity == 0) | (noisy.intensity == 1))
    assert 0.55 < at_bound < 0.7  # methods.md 1.1: about 62 % end at a bound for I = 0.3


def test_dqn_finds_the_best_region_and_ratio_of_a_bandit():
    from stfbench.pointdrop import DQNConfig, RegionDQN

    dqn = RegionDQN(DQNConfig(state_dim=5, eps_decay=200, batch=16), seed=0)
    states = np.eye(5, dtype=np.float32)  # five regions, told apart by their state
    rng = np.random.default_rng(0)
    for _ in range(1500):
        region, ratio, _ = dqn.act(states, rng)
        reward = 1.0 if (region, ratio) == (2, 1) else 0.0
        dqn.remember(states[region], ratio, reward + rng.normal(0, 0.05), states[region])
        dqn.learn(rng)
    assert dqn.epsilon() < 0.06
    greedy = [dqn.act(states, np.random.default_rng(k))[:2] for k in range(50)]
    assert sum(g == (2, 1) for g in greedy) >= 45  # exploration is now ~5 %


def test_explore_then_greedy_is_act():
    """lga asks explore() first and builds its costly states only for greedy(); the choices and the
    random stream must be those of act()."""
    from stfbench.pointdrop import DQNConfig, RegionDQN

    states = np.random.default_rng(3).random((6, 4)).astype(np.float32)
    one, two = (RegionDQN(DQNConfig(state_dim=4, eps_decay=30), seed=0) for _ in range(2))
    rng_one, rng_two = np.random.default_rng(5), np.random.default_rng(5)
    via_act, via_split = [], []
    for _ in range(120):
        via_act.append(one.act(states, rng_one))
        explored = two.explore(len(states), rng_two)
        via_split.append((*explored, True) if explored is not None else (*two.greedy(states), False))
    assert via_act == via_split
    assert 10 < sum(e for *_, e in via_act) < 110  # both branches were taken
    assert rng_one.random() == rng_two.random() and one.samples == two.samples == 120


def test_dqn_epsilon_replay_and_soft_target_update():
    import torch

    from stfbench.pointdrop import DQNConfig, RegionDQN

    dqn = RegionDQN(DQNConfig(state_dim=3, eps_decay=100, capacity=40, batch=8, tau=0.01), seed=1)
    assert dqn.epsilon() == pytest.approx(0.9)
    rng = np.random.default_rng(0)
    explored = [dqn.act(np.zeros((4, 3), np.float32), rng)[2] for _ in range(100)]
    assert dqn.epsilon() == pytest.approx(0.05 + 0.85 * np.exp(-1))
    assert 0.45 < np.mean(explored) < 0.8  # epsilon fell from 0.9 to 0.36 over these draws
    assert dqn.learn(rng) is None  # nothing to learn from yet
    for k in range(60):
        dqn.remember([k, 0, 0], 0, 1.0, [k, 0, 0])
    assert len(dqn.memory) == 40 and dqn.memory[0][0][0] == 20  # the oldest transitions left
    before = [t.detach().clone() for t in dqn.target.parameters()]
    dqn.learn(rng)
    for t, b, q in zip(dqn.target.parameters(), before, dqn.q.parameters(), strict=True):
        torch.testing.assert_close(t, 0.99 * b + 0.01 * q.detach())


def test_gt_ratio_released_counts_everything_but_car():
    from stfbench.pointdrop import gt_ratio

    labels = np.array([0, 0, 5, 8, IGNORE], np.uint8)  # car, car, person, road, ignore
    assert gt_ratio(labels, "released") == pytest.approx(3 / 5)
    assert gt_ratio(labels, "things") == pytest.approx(3 / 5)  # car, car, person are things
    assert gt_ratio(np.array([8, 9, IGNORE], np.uint8), "things") == 0.0


def test_lidarweather_released_drops_half_the_points_with_probability_epsilon():
    method = build("lidarweather", lpd="released")
    a = identified_scan(np.random.default_rng(8), 2000, 0)
    rng = np.random.default_rng(0)
    sizes = [len(method._released_drop([a], rng)[0]) for _ in range(400)]
    dropped = np.mean([s < 1500 for s in sizes])
    assert 0.02 <= dropped <= 0.2  # epsilon 0.05 + 0.85 exp(-t / 2.8), 2.8 = 1.4 % of 200 samples: ~0.057
    assert all(s == 2000 or 800 < s < 1200 for s in sizes)


def test_lidarweather_learned_resumes_exactly(tmp_path, trained):
    import signal

    from stfbench.engine.run import Request, run

    # the `trained` fixture keeps the "methods" preset registered (and the data cached) for the module
    req = Request(methods=["lidarweather"], seeds=[0], preset="methods", runs_dir=tmp_path / "runs",
                  checkpoints=tmp_path / "ck")  # fmt: skip

    def progress(label, done, total):
        if label.startswith("train") and done == 10:
            signal.raise_signal(signal.SIGINT)

    from stfbench.engine.stop import Interrupted

    with pytest.raises(Interrupted, match="interrupted after step 10"):
        run(req, progress=progress)
    ((_, record, err),) = run(req)
    assert err is None and record["training"]["resumed_at"] == 10
    assert record["confusion"] == trained["lidarweather"][0]["confusion"]


# --- the paper's method ----------------------------------------------------------------------------------


def test_seam_cut_global_knn_never_crosses_the_seam():
    from stfbench.neighbours import global_knn, seam_cut_global_knn

    rng = np.random.default_rng(9)
    az = rng.uniform(np.pi - 0.05, np.pi + 0.05, 800)  # a wall straddling the seam behind the car
    xyz = np.stack([10 * np.cos(az), 10 * np.sin(az), rng.uniform(-1, 1, 800)], 1)
    cut, full = seam_cut_global_knn(xyz, 8), global_knn(xyz, 8)
    side = np.sign(xyz[:, 1])
    assert (side[cut] == side[:, None]).all(1).mean() > 0.99  # all but points short of same-side candidates
    assert (side[full] != side[:, None]).any()


def test_the_four_neighbourhood_components_are_distinct():
    from stfbench.neighbours import neighbourhoods

    xyz = simulate_xyz()
    variants = {
        (c, loc): neighbourhoods(xyz, 8, 128, circular=c, local=loc) for c in (True, False) for loc in (True, False)
    }
    keys = list(variants)
    for i, a in enumerate(keys):
        for b in keys[i + 1 :]:
            assert not np.array_equal(variants[a], variants[b]), (a, b)


def simulate_xyz():
    from stfbench.synth.worlds import simulate

    s = simulate("semantickitti", 2, 0)[0]
    return s.points[::4, :3].copy()


def test_vulnerability_is_high_at_edges_and_sparse_points():
    from stfbench_methods.lga import Params, geometry

    rng = np.random.default_rng(10)
    grid = np.stack(np.meshgrid(np.arange(0, 6, 0.25), np.arange(0, 6, 0.25), indexing="ij"), -1).reshape(-1, 2)
    plane = np.concatenate([grid + [20, 0], np.zeros((len(grid), 1))], 1)
    lone = np.array([[20.0, 12.0, 3.0]])  # far from everything
    pts = np.concatenate([plane, lone]).astype(np.float32)
    scan = Scan(np.concatenate([pts, rng.random((len(pts), 1), dtype=np.float32)], 1))
    cues = geometry(scan, Params(k=8, window=64, pool=0.1))
    assert cues.s.min() >= 0 and cues.s.max() <= 1
    interior = np.flatnonzero((np.abs(pts[:, 0] - 23) < 1) & (np.abs(pts[:, 1] - 3) < 1))
    corner = np.flatnonzero((pts[:, 0] == 20) & (pts[:, 1] == 0))
    assert cues.s[-1] > cues.s[corner].max() > cues.s[interior].mean()


def test_adapter_computes_equations_1_to_3():
    """l_ik = phi([p_i, p_k, p_i - p_k, mu_i, d_i]), c_ik = softmax_k FC(l_ik), f_i = sum_k c_ik l_ik,
    g_i = [MLP([v_i, f_i]), p_i], written out literally against the adapter's factored phi."""
    import torch
    from stfbench_methods.lga import Adapter

    torch.manual_seed(0)
    m, k = 50, 6
    p, mu, d, v = torch.randn(m, 3), torch.randn(m, 3), torch.rand(m, 2), torch.randn(m, 4)
    nbr = torch.randint(0, m, (m, k))
    adapter = Adapter(8)
    rows = torch.tensor([3, 7, 11])
    pi, pk = p[rows][:, None].expand(-1, k, -1), p[nbr[rows]]
    x = torch.cat([pi, pk, pi - pk, mu[rows][:, None].expand(-1, k, -1), d[rows][:, None].expand(-1, k, -1)], 2)
    ell = adapter.phi(x)
    f = (torch.softmax(adapter.fc(ell), dim=1) * ell).sum(1)
    expected = torch.cat([adapter.mlp(torch.cat([v[rows], f], 1)), p[rows]], 1)
    torch.testing.assert_close(adapter(rows, p, nbr, mu, d, v), expected)


def test_lga_without_drop_only_reweights_and_with_drop_trains_the_adapter(trained):
    record, err = trained["lga"]
    assert err is None and "adapter" in record["training"]["curve"][-1]
    without = build("lga", drop="false")
    assert without.modules() is None and without.dqn is None and not without.drops_points  # nothing to log
    method = build("lga")
    assert sum(p.numel() for p in method.modules().parameters()) > 0 and method.dqn is not None


# --- what a drop removes, fidelity fixes (issue #12) -----------------------------------------------------


@pytest.mark.parametrize("name", list(METHODS))
def test_a_method_that_drops_points_records_the_share_at_every_step(trained, name):
    record, _ = trained[name]
    stats = record["training"]["stats"]
    if METHODS[name].drops_points:
        share = stats["drop_share"]
        assert share["steps"] == len(share["values"]) == TRAIN.iterations
        assert 0 <= share["min"] <= share["p50"] <= share["max"] <= 1 and share["max"] > 0
        assert share["mean"] == pytest.approx(np.mean(share["values"]), abs=1e-6)
    else:
        assert "drop_share" not in stats  # nothing dropped, nothing claimed


@pytest.mark.parametrize(("name", "drops"), [("lidarweather", 1), ("lga", 1), ("lga", 3)])
def test_the_recorded_drop_share_is_what_the_mask_removed(name, drops, monkeypatch):
    import torch

    from stfbench import pointdrop
    from stfbench.backbones import build_backbone
    from stfbench.methods import Step

    masks, regions = [], []
    real = pointdrop.drop_region

    def drop_region(index, region, ratio, rng):
        regions.append(region)
        masks.append(real(index, region, ratio, rng))
        return masks[-1]

    monkeypatch.setattr(pointdrop, "drop_region", drop_region)
    rng = np.random.default_rng(3)
    scans = [identified_scan(rng, 3000, 0), identified_scan(rng, 2000, 3000)]
    sets = {"region": "25"} | ({"drops": str(drops)} if drops > 1 else {})  # 25 m cells: a visible share
    method = build(name, **sets)
    backbone = build_backbone("rangeunet", width=256, channels=8)
    method.training_step(Step(backbone, scans, 0, 10, np.random.default_rng(0), torch.device("cpu"), scans))
    logged = method.pop_logged()
    assert len(masks) == 2 * drops and len(method._transitions) == 2 * drops
    kept = [np.logical_and.reduce(masks[k * drops : (k + 1) * drops]) for k in range(2)]  # per scan
    assert all(len(set(regions[k * drops : (k + 1) * drops])) == drops for k in range(2))  # distinct regions
    assert logged["drop_share"] == pytest.approx(np.mean([1 - m.mean() for m in kept]))
    assert logged["drop_share"] > 0 and method.pop_logged() == {}  # cleared for the next step


def test_a_chosen_region_that_owns_no_voxel_takes_the_voxels_of_its_points(monkeypatch):
    """A pooling voxel belongs to one region (its last point's), so with voxels coarser than the regions
    some regions own none. Chosen, such a region's cues are those of the voxels its points fell in: its
    state, TD target and losses stay finite (an empty mean would be NaN)."""
    import torch
    from stfbench_methods import lga as L

    from stfbench.backbones import build_backbone
    from stfbench.methods import Step

    real, orphans = L.LGA._regions, []

    def regions(self, scan, cues, ent):
        index, voxel_region, rest = real(self, scan, cues, ent)
        orphans.append(sorted(set(np.unique(index)) - set(np.unique(voxel_region))))
        return index, voxel_region, rest

    monkeypatch.setattr(L.LGA, "_regions", regions)

    def choose(self, *args):
        assert orphans[-1], "no region without a voxel: the case under test did not arise"
        return orphans[-1][0], 0

    monkeypatch.setattr(L.LGA, "_choose", choose)
    scans = [identified_scan(np.random.default_rng(3), 3000, 0)]
    method = build("lga", pool="4", region="1")  # 4 m voxels over 1 m regions
    backbone = build_backbone("rangeunet", width=256, channels=8)
    losses = method.training_step(Step(backbone, scans, 0, 10, np.random.default_rng(0), torch.device("cpu"), scans))
    assert all(bool(torch.isfinite(v)) for v in losses.values())
    state, _, reward, nxt = method._transitions[0]
    assert np.isfinite(state).all() and np.isfinite(nxt).all() and np.isfinite(reward)


def test_kappa_scales_l_after_as_eq_5_writes_it():
    import torch
    from stfbench_methods.lga import weighted_ce

    from stfbench.backbones import Output
    from stfbench.methods import Step, class_weights

    g = torch.Generator().manual_seed(0)
    logits = torch.randn(500, 19, generator=g)
    labels = torch.randint(0, 19, (500,), generator=g)
    out = Output(logits, None, torch.ones(500, dtype=torch.bool), torch.tensor([0, 500]))
    eq4 = weighted_ce(out, labels)
    for kappa in (0.0, 1.0, 5.0):
        assert float(weighted_ce(out, labels, torch.full((500,), 1.0 + kappa))) == pytest.approx(
            (1 + kappa) * float(eq4)
        )
    w = class_weights(labels)[labels]
    w = w / w.mean()  # w_c normalised to mean 1 over the N points
    by_hand = (w * torch.nn.functional.cross_entropy(logits, labels, reduction="none")).mean()
    assert float(eq4) == pytest.approx(float(by_hand))  # (1/N) sum_i w_{y_i} CE_i
    recipe = Step(None, [], 0, 1, np.random.default_rng(0), torch.device("cpu"), [], "inverse_sqrt")
    assert float(eq4) == pytest.approx(float(recipe.cross_entropy(out, labels)))  # the base loss, same scale


def test_lga_carries_the_recipes_lovasz_weight_with_and_without_the_drop():
    """Every Table III row has the recipe's Lovász term on ``L_before`` and on ``L_after`` (so Drop ✓ and
    Drop ✗ differ by the drop, not by the weight of the recipe's main term)."""
    import torch

    from stfbench.backbones import build_backbone
    from stfbench.methods import Step

    rng = np.random.default_rng(0)
    scans = [identified_scan(rng, 3000, 0), identified_scan(rng, 3000, 3000)]
    backbone = build_backbone("rangeunet", width=256, channels=4)
    for drop in ("false", "true"):
        terms = {}
        for lovasz in (0.0, 1.0):  # the same step twice (same weights, draws and method state) but the term
            torch.manual_seed(0)
            step = Step(backbone, scans, 0, 10, np.random.default_rng(1), torch.device("cpu"), scans,
                        "inverse_sqrt", lovasz=lovasz)  # fmt: skip
            terms[lovasz] = build("lga", drop=drop, kappa="0").training_step(step)
        for term in ("before", "after"):
            assert float(terms[1.0][term].detach()) > float(terms[0.0][term].detach()) + 1e-3, (drop, term)


def test_the_losses_leave_out_the_points_the_backbone_does_not_supervise():
    """A range view supervises one point a pixel (``train_mask``): the cross-entropy, its batch class
    weights and the Lovasz term are those of the supervised points alone."""
    from types import SimpleNamespace

    import torch
    import torch.nn.functional as F

    from stfbench.backbones import Output
    from stfbench.methods import Step, class_weights, cross_entropy, lovasz_softmax

    g = torch.Generator().manual_seed(1)
    logits, labels = torch.randn(200, 19, generator=g), torch.randint(0, 19, (200,), generator=g)
    labels[:50] = 3  # the unsupervised points all of one class: counted, they would change the weights
    mask = torch.ones(200, dtype=torch.bool)
    mask[:50] = False
    out = Output(logits, None, mask, torch.tensor([0, 200]))
    kept = F.cross_entropy(logits[50:], labels[50:], weight=class_weights(labels[50:]))
    assert float(cross_entropy(out, labels, "batch")) == pytest.approx(float(kept), rel=1e-6)
    assert float(cross_entropy(out, labels)) == pytest.approx(float(F.cross_entropy(logits[50:], labels[50:])))
    lovasz = Step.lovasz_term(SimpleNamespace(lovasz=1.0), out, labels)
    assert float(lovasz) == pytest.approx(float(lovasz_softmax(logits[50:], labels[50:])))


def test_batch_class_weights_are_the_batchs_and_another_word_is_refused():
    import torch

    from stfbench.backbones import Output
    from stfbench.methods import class_weights, cross_entropy

    g = torch.Generator().manual_seed(0)
    logits, labels = torch.randn(200, 19, generator=g), torch.randint(0, 19, (200,), generator=g)
    out = Output(logits, None, torch.ones(200, dtype=torch.bool), torch.tensor([0, 200]))
    assert float(cross_entropy(out, labels, "batch")) == float(cross_entropy(out, labels, class_weights(labels)))
    # the weights themselves, from counts by hand: 3 points of class 0, 8 of class 1, 2 ignored
    counted = torch.tensor([0] * 3 + [1] * 8 + [IGNORE] * 2)
    raw = np.array([(3 + 1) ** -0.5, (8 + 1) ** -0.5])  # (n_c + 1)^-1/2
    w = class_weights(counted).numpy()
    assert w[:2] == pytest.approx(raw / raw.mean())  # mean 1 over the classes present
    assert w[2:] == pytest.approx(np.full(17, 1.0 / raw.mean()))  # an absent class: (0 + 1)^-1/2, same scale
    with pytest.raises(StfbenchError, match="weight='bacth': expected a tensor of class weights, 'batch' or None"):
        cross_entropy(out, labels, "bacth")
    # both weights, torch's convention: sum_i w_i CE_i / sum_i w_i, w_i = class weight x point weight
    c, p = torch.rand(19, generator=g) + 0.5, torch.rand(200, generator=g) + 0.5
    w = c[labels] * p
    by_hand = (w * torch.nn.functional.cross_entropy(logits, labels, reduction="none")).sum() / w.sum()
    assert float(cross_entropy(out, labels, c, point_weight=p)) == pytest.approx(float(by_hand))


def test_two_run_seeds_give_two_dqn_initialisations_and_one_seed_one():
    from stfbench.engine.run import Request, resolve
    from stfbench.engine.train import build as build_run

    _, _, _, jobs = resolve(Request(methods=["lidarweather"], seeds=[0, 1, 0], preset="ci"))
    preset = presets.get_preset("ci")
    weights = []
    for job in jobs:
        _, method = build_run(job.config, preset, 8, __import__("torch").device("cpu"))
        weights.append(method.dqn.q[0].weight.detach().clone())
    assert not weights[0].equal(weights[1]) and weights[0].equal(weights[2])


def test_polarmix_released_paste_adds_the_instances_and_two_rotated_copies():
    a = identified_scan(np.random.default_rng(1), 2000, 0)
    b = identified_scan(np.random.default_rng(2), 1500, 2000)
    things = int(np.isin(b.labels, THINGS).sum())
    for paste, copies in (("released", 3), ("rotated", 2)):
        method = build("polarmix", swap_prob="0", paste=paste)
        out = method.augment(a, np.random.default_rng(0), [b])
        assert len(out) == len(a) + copies * things, paste
        pasted = out.raw_labels.astype(np.int64) >= 2000
        unrotated = np.isin(out.xyz[pasted], b.xyz).all(axis=1).sum()  # copies at angle 0 keep x, y, z
        assert unrotated == (things if paste == "released" else 0)  # released: the instances themselves once


def test_ntn_beam_distillation_is_zero_for_identical_views_and_grows_with_a_corruption_of_one_ring():
    import torch
    from stfbench_methods.ntn import beam_distillation

    z = torch.nn.functional.normalize(torch.randn(600, 8, generator=torch.Generator().manual_seed(0)), dim=1)
    beam = torch.arange(600) % 6
    assert float(beam_distillation(z, z.clone(), beam, beam, 6)) == 0.0
    shift = torch.zeros(8)
    shift[0] = 1.0
    for s in (0.1, 0.5, 2.0):  # only ring 2 moves: its mean moves by s, one beam of six contributes s^2
        corrupt = z.clone()
        corrupt[beam == 2] += s * shift
        assert float(beam_distillation(z, corrupt, beam, beam, 6)) == pytest.approx(s**2 / 6, rel=1e-5)
    kept = beam != 5  # a beam the corrupted view lost entirely is not compared
    assert float(beam_distillation(z, z[kept], beam, beam[kept], 6)) == 0.0


def test_ntn_feature_binding_pulls_each_point_to_its_superclass_prototype():
    import torch
    from stfbench_methods.ntn import _SUPER_OF, SUPERCLASSES, feature_binding

    from stfbench.taxonomy import CLASS_NAMES

    assert sorted(c for members in SUPERCLASSES.values() for c in members) == sorted(CLASS_NAMES)
    assert int(_SUPER_OF[CLASS_NAMES.index("bicyclist")]) == int(_SUPER_OF[CLASS_NAMES.index("person")])
    assert int(_SUPER_OF[CLASS_NAMES.index("car")]) != int(_SUPER_OF[CLASS_NAMES.index("road")])
    bank = torch.eye(len(SUPERCLASSES), 8)
    seen = torch.ones(len(SUPERCLASSES), dtype=torch.bool)
    sup = torch.tensor([0, 1, 2, 3])
    assert float(feature_binding(bank[sup].clone(), sup, bank, seen)) == 0.0  # features on their prototypes
    z = bank[sup].clone()
    z[0] = bank[3]  # a vehicle point that drifted onto the flat prototype: distance^2 = 2, one of four points
    assert float(feature_binding(z, sup, bank, seen)) == pytest.approx(2 / 4)
    seen[0] = False  # a superclass without a prototype yet is left out
    assert float(feature_binding(z, sup, bank, seen)) == 0.0


def test_ntn_bank_starts_at_a_superclass_first_prototype_then_moves_with_its_momentum():
    import torch

    method = build("ntn")
    bank = method.memory
    dim = bank.bank.shape[1]
    protos = torch.nn.functional.normalize(torch.randn(7, dim, generator=torch.Generator().manual_seed(0)), dim=1)
    present = torch.tensor([True, True, False, False, False, False, False])
    method._prototypes = (protos, present)
    method.after_step(None, {})
    assert torch.equal(bank.bank[:2], protos[:2]) and bank.bank[2:].abs().sum() == 0
    assert bank.seen.tolist() == present.tolist()
    later = present.clone()
    later[2] = True  # superclass 2 appears now: set, not blended with the zeros it held
    method._prototypes = (-protos, later)
    method.after_step(None, {})
    torch.testing.assert_close(bank.bank[:2], 0.99 * protos[:2] - 0.01 * protos[:2])  # P <- 0.99 P + 0.01 mean
    assert torch.equal(bank.bank[2], -protos[2]) and bank.bank[3:].abs().sum() == 0


def test_dglss_keeps_whole_rings_and_its_consistencies_vanish_for_identical_views():
    import torch
    from stfbench_methods.dglss import class_correlation, scc, sifc, sparser_view

    from stfbench.geometry import beam_rows
    from stfbench.synth.worlds import simulate

    scan = simulate("semantickitti", 2, 0)[0]
    scan = Scan(scan.points, np.zeros(len(scan.points), np.uint8))
    keep = sparser_view(scan, np.random.default_rng(0), 0.3, 0.7)
    ring = beam_rows(scan.xyz, 64)
    kept = set(ring[keep])
    assert 19 <= len(kept) <= 44 and not set(ring[np.setdiff1d(np.arange(len(ring)), keep)]) & kept  # whole rings
    g = torch.Generator().manual_seed(0)
    f = torch.randn(len(scan), 8, generator=g)
    everything = np.arange(len(scan))
    assert float(sifc(f, f.clone(), scan.xyz, everything, 3, 0.707)) == 0.0  # nothing dropped, same features
    shifted = f[everything].clone() + 0.25
    assert float(sifc(f, shifted, scan.xyz, everything, 3, 0.707)) == pytest.approx(0.25)  # |f_orig - f_aug|
    y = torch.randint(0, 19, (len(scan),), generator=g)
    c = class_correlation(f, y)
    assert torch.allclose(torch.diagonal(c), torch.ones(19)) and float(scc([c, c.clone()])) == 0.0
    other = class_correlation(f + torch.randn(len(scan), 8, generator=g), y)
    assert float(scc([c, other])) > 0


def test_dglss_infers_a_dropped_points_target_from_its_affine_kept_neighbours():
    import torch
    from stfbench_methods.dglss import sifc

    # four points on a line; point 1 is dropped: its neighbours are 0 (at 1 m) and 2 (at 2 m), point 3 (at 4 m)
    # has the opposite original feature, so the affinity gate (cosine < 0.707) leaves it out
    xyz = np.array([[0, 0, 0], [1, 0, 0], [3, 0, 0], [5, 0, 0]], np.float64)
    f_orig = torch.tensor([[1.0, 0.0], [1.0, 0.0], [1.0, 0.1], [-1.0, 0.0]])
    keep = np.array([0, 2, 3])
    f_aug = torch.tensor([[2.0, 0.0], [4.0, 0.0], [9.0, 9.0]])  # the sparse view's features of points 0, 2, 3
    w = np.array([1 / (1 + 1e-7), 1 / (2 + 1e-7)])
    target = (w[0] * np.array([2.0, 0.0]) + w[1] * np.array([4.0, 0.0])) / w.sum()  # point 3 gated out
    direct = np.abs(f_orig.numpy()[keep] - f_aug.numpy())
    inferred = np.abs(f_orig.numpy()[1] - target)
    by_hand = np.concatenate([direct, inferred[None]]).mean()
    assert float(sifc(f_orig, f_aug, xyz, keep, 3, 0.707)) == pytest.approx(by_hand, rel=1e-6)


def test_dglss_scc_compares_only_the_classes_present_in_both_scans():
    import torch
    from stfbench_methods.dglss import class_correlation, scc

    z = torch.tensor([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    full = class_correlation(z, torch.tensor([0, 1, 2]))  # classes 0, 1 (at 45 degrees) and 2 present
    part = class_correlation(torch.tensor([[1.0, 0.0], [1.0, 0.0]]), torch.tensor([0, 1]))  # class 2 absent
    both = (full != 0) & (part != 0)
    assert not both[2].any() and not both[:, 2].any() and both[:2, :2].all()  # class 2's row and column out
    # |cos 45 - 1| in the two off-diagonal entries, 0 on the diagonal: the mean of four entries
    assert float(scc([full, part])) == pytest.approx((1 - 2**-0.5) / 2, rel=1e-6)


def test_dglss_and_unimix_refuse_a_lower_bound_above_the_upper():
    from stfbench.methods import method_params

    with pytest.raises(StfbenchError, match="keep_low 0.8 is above keep_high 0.5"):
        method_params("dglss", {"keep_low": "0.8", "keep_high": "0.5"})
    with pytest.raises(StfbenchError, match="keeps no ring of 64"):
        method_params("dglss", {"keep_low": "0.01"})
    with pytest.raises(StfbenchError, match="bands_min 5 is above bands_max 3"):
        method_params("unimix", {"bands_min": "5", "bands_max": "3"})


def test_mmd_is_zero_for_equal_samples_and_grows_with_a_shift():
    import torch
    from stfbench_methods.mmd import mmd2

    x = torch.randn(300, 8, generator=torch.Generator().manual_seed(0))
    assert float(mmd2(x, x.clone())) == pytest.approx(0.0, abs=1e-6)
    shifts = [float(mmd2(x, x + s)) for s in (0.1, 0.5, 2.0)]
    assert 0 < shifts[0] < shifts[1] < shifts[2]


def test_an_mmd_step_with_no_labelled_point_trains_on_its_cross_entropies_and_is_not_nan():
    import torch

    from stfbench.backbones import build_backbone
    from stfbench.methods import Step

    rng = np.random.default_rng(0)
    scans = [identified_scan(rng, 2000, 0, ignore_share=1.0), identified_scan(rng, 2000, 2000)]  # one all ignore
    backbone = build_backbone("rangeunet", width=256, channels=8)
    method = build("mmd", samples=64)
    alone = method.training_step(Step(backbone, scans[:1], 0, 10, np.random.default_rng(0), torch.device("cpu"), scans))
    assert float(alone["mmd"].detach()) == 0.0 and all(torch.isfinite(v.detach()) for v in alone.values())
    both = method.training_step(Step(backbone, scans, 0, 10, np.random.default_rng(0), torch.device("cpu"), scans))
    assert float(both["mmd"].detach()) > 0  # with labelled points the term is there


def test_pcl_pulls_each_point_to_its_class_proxy_and_away_from_other_class_points():
    import torch
    from stfbench_methods.pcl import proxy_contrastive

    proxies = torch.eye(2, 2)
    y = torch.tensor([0, 1])
    r = proxies.clone()  # each point on its proxy, the other class orthogonal: its negative is left out (< 1e-6)
    assert float(proxy_contrastive(r, proxies, y, 12.0)) == pytest.approx(0.0, abs=1e-6)
    r = torch.nn.functional.normalize(torch.tensor([[1.0, 1.0], [1.0, 1.0]]), dim=1)  # both between the proxies
    s = 12.0 * 2**-0.5
    by_hand = -np.log(np.exp(s) / (np.exp(s) + np.exp(12.0)))  # positive cos 1/sqrt 2, negative cos 1
    assert float(proxy_contrastive(r, proxies, y, 12.0)) == pytest.approx(by_hand, rel=1e-5)
    # a second point of the same class is no negative: the loss of the pair is as if each were alone
    r2, y2 = torch.cat([r, r[:1]]), torch.tensor([0, 1, 0])
    alone = -np.log(np.exp(s) / (np.exp(s) + np.exp(12.0)))  # class 0's anchors: the class-1 point only
    both = -np.log(np.exp(s) / (np.exp(s) + 2 * np.exp(12.0)))  # the class-1 anchor: two class-0 points
    assert float(proxy_contrastive(r2, proxies, y2, 12.0)) == pytest.approx((2 * alone + both) / 3, rel=1e-5)


def test_every_comparison_row_names_a_row_the_paper_reports():
    import json

    rows = {
        r["label"]
        for r in json.loads((Path(__file__).parents[1] / "src/stfbench/tables/paper/table1.json").read_text())["rows"]
    }
    for name, cls in METHODS.items():
        assert cls.paper_row in rows, name


def test_dguil_restyles_features_by_the_spread_of_their_channel_statistics_and_weighs_by_uncertainty():
    import torch
    from stfbench_methods.dguil import introspective, potential_uncertainty

    g = torch.Generator().manual_seed(0)
    alike = torch.randn(4000, 6, generator=g)  # channels with one mean and spread: S_mu, S_sigma ~ 0
    moved = potential_uncertainty(alike, torch.Generator().manual_seed(1))
    assert moved.shape == alike.shape and (moved - alike).abs().max() < 0.05
    apart = alike * torch.arange(1, 7) + 10 * torch.arange(6)  # channel statistics spread widely
    assert (potential_uncertainty(apart, torch.Generator().manual_seed(1)) - apart).abs().mean() > 1.0
    image = apart.T.reshape(1, 6, 40, 100)  # a range image's pixels are its points
    flat = potential_uncertainty(apart, torch.Generator().manual_seed(2))
    restyled = potential_uncertainty(image, torch.Generator().manual_seed(2))
    assert torch.allclose(restyled.movedim(1, -1).reshape(-1, 6), flat, atol=1e-5)
    z = torch.zeros(3, 19)  # flat logits: u = 0, the loss is the mean absolute difference
    assert float(introspective(z, z.clone())) == 0.0 and float(introspective(z, z + 0.5)) == pytest.approx(0.5)
    peaked = torch.zeros(1, 19)
    peaked[0, 0] = 19.0
    u = float(peaked.var(1, unbiased=False))
    assert float(introspective(peaked, peaked + 1.0)) == pytest.approx(np.exp(-u) + u, rel=1e-5)


def test_dguils_noise_is_a_normal_truncated_at_two():
    import torch
    from stfbench_methods.dguil import truncated_normal

    z = truncated_normal((200_000,), torch.Generator().manual_seed(0), "cpu")
    assert float(z.abs().max()) <= 2.0 and abs(float(z.mean())) < 0.01
    assert float(z.std()) == pytest.approx(0.8796, abs=0.005)  # sd of N(0, 1) truncated to [-2, 2]
    assert float((z.abs() < 1).float().mean()) == pytest.approx(0.6827 / 0.9545, abs=0.005)
    again = truncated_normal((200_000,), torch.Generator().manual_seed(0), "cpu")
    assert torch.equal(z, again)  # seeded: reruns are identical


def test_dguil_perturbs_the_student_and_the_teacher_only_inside_its_step():
    import torch

    from stfbench.backbones import build_backbone
    from stfbench.methods import Step

    rng = np.random.default_rng(3)
    scans = [identified_scan(rng, 3000, 0), identified_scan(rng, 2000, 3000)]
    method = build("dguil")
    backbone = build_backbone("rangeunet", width=256, channels=8)
    seen = []
    first_decoder_block = backbone.up[0]  # copied into the teacher with its hook
    first_decoder_block.register_forward_pre_hook(
        lambda module, args: seen.append((module is first_decoder_block, backbone.perturb_encoder is not None))
    )
    step = Step(backbone, scans, 0, 10, np.random.default_rng(0), torch.device("cpu"), scans)
    losses = method.training_step(step)
    assert seen == [(True, True), (False, True)]  # the student, then the teacher, both perturbed
    assert float(losses["ui"].detach()) > 0
    assert backbone.perturb_encoder is None and method.teacher.perturb_encoder is None  # deployed: untouched
    before = [t.clone() for t in method.teacher.parameters()]
    with torch.no_grad():  # the student moves (as an optimizer step would), so the EMA has something to follow
        for p in backbone.parameters():
            p.add_(1.0)
        for b in backbone.buffers():
            if b.is_floating_point():
                b.add_(2.0)
    method.after_step(step, losses)
    m = method.params.momentum
    assert 0 < m < 1
    for old, t, s in zip(before, method.teacher.parameters(), backbone.parameters(), strict=True):
        assert torch.allclose(t, m * old + (1 - m) * s, atol=1e-6)  # teacher = m teacher + (1 - m) student
    teacher_buffers = dict(method.teacher.named_buffers())
    assert all(torch.equal(teacher_buffers[n], b) for n, b in backbone.named_buffers())  # buffers: copied


def test_unimix_pitch_bands_are_equal_slices_of_the_field_of_view():
    from stfbench_methods.unimix import pitch_bands

    pitches = np.radians([2.0, -10.0, -24.0, 10.0, -40.0])  # 4 bands of 7 degrees from +3 to -25, clamped
    xyz = np.stack([np.cos(pitches), np.zeros(5), np.sin(pitches)], axis=1) * 20.0
    assert pitch_bands(xyz, 4).tolist() == [0, 1, 3, 0, 3]
    assert pitch_bands(xyz, 2).tolist() == [0, 0, 1, 0, 1]


def test_unimix_mixes_alternate_pitch_bands_and_pastes_the_bridge_scans_things():
    from stfbench_methods.unimix import pitch_bands, universal_mix

    from stfbench import augment as A
    from stfbench.synth.worlds import simulate
    from stfbench.taxonomy import get_label_map

    sweeps = [simulate("semantickitti", 4, k)[0] for k in range(2)]
    kitti = get_label_map("semantickitti")
    a, b = (Scan(s.points, kitti.apply(s.raw.astype(np.uint32)).astype(np.uint8)) for s in sweeps)
    bands = pitch_bands(a.xyz, 4)
    assert set(np.unique(bands)) <= {0, 1, 2, 3} and len(np.unique(bands)) > 1
    mixed = universal_mix(a, b, np.random.default_rng(0), (4, 4))
    from_a = a.subset(bands % 2 == 0)
    from_b = b.subset((pitch_bands(b.xyz, 4) % 2 == 1) | np.isin(b.labels, THINGS))
    assert len(mixed) == len(from_a) + len(from_b)
    assert np.array_equal(mixed.points, np.concatenate([from_a.points, from_b.points]))
    assert np.array_equal(mixed.labels, np.concatenate([from_a.labels, from_b.labels]))  # labels move with points
    clear = A.adverse_weather(a, np.random.default_rng(0), "light_fog", severity=0.0)  # no fog: nothing changes
    assert np.array_equal(clear.labels, a.labels) and np.array_equal(clear.points, a.points)
    fog = A.adverse_weather(a, np.random.default_rng(0), "dense_fog", severity=0.08)
    assert len(fog) < len(a) and fog.intensity.mean() < a.intensity.mean() and (fog.labels == IGNORE).any()


def test_unimix_without_a_weather_family_never_bridges_through_it_and_unset_draws_as_before(monkeypatch):
    """The ``bridge`` study's check: ``without=snow`` draws its bridge from the three other weathers;
    unset, the bridge draws exactly the weathers (and so the numbers) it drew before the parameter existed,
    and the parameter is not in the run's key, so the records made before it are still this method's."""
    from stfbench_methods import unimix

    from stfbench.methods import key_params, method_params

    drawn = []
    monkeypatch.setattr(unimix.A, "adverse_weather", lambda scan, rng, weather: drawn.append(weather) or scan)
    monkeypatch.setattr(unimix, "universal_mix", lambda a, b, rng, bands: a)
    scan = Scan(np.zeros((4, 4), np.float32), np.zeros(4, np.uint8))

    def bridges(sets):
        drawn.clear()
        method, rng = build("unimix", **sets), np.random.default_rng(3)
        for _ in range(400):
            method.augment(scan, rng, [scan, scan])
        return list(drawn)

    assert set(bridges({"without": "snow"})) == {"dense_fog", "light_fog", "rain"}
    assert set(bridges({"without": "fog"})) == {"rain", "snow"}
    rng, before = np.random.default_rng(3), []
    for _ in range(400):  # the draws of the code before ``without``: p, the partner, one of four weathers
        rng.random(), rng.integers(2)
        before.append(WEATHERS[int(rng.integers(len(WEATHERS)))])
    assert bridges({}) == before
    assert key_params(method_params("unimix", {})) == {"p": 1.0, "bands_min": 2, "bands_max": 6}
    assert key_params(method_params("unimix", {"without": "rain"}))["without"] == "rain"
    assert method_params("unimix", {"without": "none"}).without is None
    with pytest.raises(StfbenchError, match="method unimix parameter without: 'hail' is not one of fog, rain, snow"):
        method_params("unimix", {"without": "hail"})
