"""The demo town: deterministic, and neither trivial nor impossible for raw pixels."""
import cv2
import numpy as np
import pytest

from caevpr.datasets import town
from caevpr.config import params
from caevpr.datasets import robotcar
from caevpr.datasets.traversal import EvalPair, Traversal
from caevpr.datasets.images import read_image


@pytest.fixture(scope="module")
def world():
    return town.build_world(seed=3, blocks=6, block_m=80.0, street_m=14.0, route_m=1200.0)


def test_rendering_is_deterministic(world):
    a, b = town.Renderer(world, 96, 72), town.Renderer(world, 96, 72)
    d = town.plan_drive(world, "x", "night", seed=5, frame_m=10.0)
    np.testing.assert_array_equal(a.frame(d, 3), b.frame(d, 3))
    assert town.build_world(3, 6, 80.0, 14.0, 1200.0).route.tolist() == world.route.tolist()


def _tiny_pixels(world, condition, seed):
    r = town.Renderer(world, 160, 120)
    d = town.plan_drive(world, condition, condition, seed, frame_m=6.0)
    feats = []
    for k in range(len(d.timestamps)):
        g = cv2.resize(cv2.cvtColor(r.frame(d, k), cv2.COLOR_RGB2GRAY), (32, 24), interpolation=cv2.INTER_AREA)
        g = g.astype(np.float32).ravel()
        g = (g - g.mean()) / (g.std() + 1e-6)
        feats.append(g / np.linalg.norm(g))
    trav = Traversal(condition, condition, tuple(str(k) for k in range(len(feats))), positions=d.positions)
    return trav, np.asarray(feats)


def _recall_at_1(db, xdb, q, xq, radius_m=10.0):
    pair = EvalPair.from_radius("p", db, q, radius_m)
    xq = xq[[int(name) for name in pair.query.images]]  # queries kept by the pair (those with a positive)
    top1 = np.argmax(xq @ xdb.T, axis=1)
    recall = np.mean([t in set(p) for t, p in zip(top1, pair.positives)])
    chance = np.mean([len(p) for p in pair.positives]) / len(db)
    return recall, chance


def test_night_is_hard_but_not_impossible_for_raw_pixels(world):
    db, xdb = _tiny_pixels(world, "sun_cloud", 1)
    same, xsame = _tiny_pixels(world, "sun_cloud", 2)  # another sun/cloud drive: own offsets, cars, clouds
    night, xnight = _tiny_pixels(world, "night", 3)
    r_same, chance = _recall_at_1(db, xdb, same, xsame)
    r_night, chance_night = _recall_at_1(db, xdb, night, xnight)
    print(f"R@1 sun/cloud vs sun/cloud {r_same:.3f}, night vs sun/cloud {r_night:.3f}, chance {chance_night:.3f}")
    assert r_same > 0.35
    assert r_night < 0.5 * r_same  # clearly lower across day and night
    assert r_night > 2.0 * chance_night  # clearly more than chance


def test_generate_writes_the_robotcar_sdk_layout(tmp_path):
    p = params.DemoParams(seed=1, blocks=4, block_m=60.0, street_m=14.0, route_m=200.0, frame_m=15.0,
                          width=64, height=48, gps_noise_m=1.0,
                          traversals=[params.DemoTraversal(name="a", condition="sun_cloud"),
                                      params.DemoTraversal(name="b", condition="snow")])
    summary = town.generate(p, tmp_path / "demo", workers=1)
    for name in ("a", "b"):
        run = robotcar.read_run(tmp_path / "demo", name, "x")
        assert len(run) == summary["traversals"][name]["images"] >= 10
        assert read_image(run.images[0], run.image_format).shape == (48, 64, 3)
        steps = np.linalg.norm(np.diff(run.positions, axis=0), axis=1)
        assert np.median(steps) == pytest.approx(15.0, abs=3.0)  # GPS noise of a metre or two
    assert not list(tmp_path.glob(".demo.tmp*"))


def test_the_town_is_rendered_only_when_the_run_reads_it(tmp_path):
    """configs/nordland.yaml reads real data: its demo stage leaves a note, not minutes of rendering."""
    from caevpr.config import params
    from conftest import ROOT

    assert town.needed(params.load(ROOT / "params.yaml"), "data/demo")
    nordland = params.load(ROOT / "configs/nordland.yaml")
    assert not town.needed(nordland, "data/demo") and not town.needed(params.load(ROOT / "configs/paper.yaml"), "data/demo")
    out = tmp_path / "demo"
    assert town.skip(out, nordland.data.root) == {"rendered": False, "data.root": nordland.data.root}
    assert [p.name for p in out.iterdir()] == [town.SKIPPED] and nordland.data.root in (out / town.SKIPPED).read_text()
