"""params.yaml validation: bad values stop with a message naming the key, the value and what is allowed."""
import copy

import pytest
import yaml

from caevpr.config import params
from caevpr.config.params import ParamsError, parse
from conftest import ROOT


@pytest.fixture
def raw():
    return yaml.safe_load((ROOT / "params.yaml").read_text())


def test_repository_params_are_valid():
    p = params.load(ROOT / "params.yaml")
    assert p.split.radius_m == 25.0
    assert p.split.buffer_m >= p.split.radius_m  # the default buffer is no smaller than the positive radius


def _error(raw) -> str:
    with pytest.raises(params.ParamsError) as err:
        params.parse(raw, "params.yaml")
    return str(err.value)


def test_typo_in_a_key_names_the_key(raw):
    raw["split"]["radius_mm"] = raw["split"].pop("radius_m")
    msg = _error(raw)
    assert "split.radius_mm" in msg and "unknown key" in msg
    assert "split.radius_m: required key is missing" in msg


def test_wrong_type_names_key_and_value(raw):
    raw["demo"]["seed"] = "seven"
    msg = _error(raw)
    assert "demo.seed" in msg and "'seven'" in msg and "integer" in msg


def test_out_of_range_names_the_limit(raw):
    raw["split"]["radius_m"] = -5.0
    msg = _error(raw)
    assert "split.radius_m = -5.0" in msg and "greater than 0" in msg


def test_shares_must_sum_to_one(raw):
    raw["split"]["shares"]["train"] = 0.9
    assert "must be 1" in _error(raw)


def test_pair_must_name_a_known_traversal(raw):
    raw["split"]["pairs"][0]["query"] = "dusk"
    msg = _error(raw)
    assert "split.pairs[0].query='dusk'" in msg and "data.traversals" in msg


def test_a_region_database_names_a_known_traversal_of_the_split_dataset_once(raw):
    """`database: <name>@region` (the paper's Nordland protocol) is checked like any database, and only the split
    dataset has regions; one pair named twice would share a results folder."""
    import copy

    raw["split"]["pairs"].append({"database": "sun_cloud@region", "query": "snow"})
    P = params.parse(copy.deepcopy(raw))
    assert P.split.pairs[-1].name == "sun_cloud@region__snow" and P.split.pairs[-1].database_traversal == "sun_cloud"
    raw["split"]["pairs"][-1]["database"] = "sun@region"
    msg = _error(copy.deepcopy(raw))
    assert "split.pairs[4].database='sun@region'" in msg and "may end in @region" in msg
    raw["split"]["pairs"][-1] = dict(raw["split"]["pairs"][0])
    assert "names a pair twice" in _error(copy.deepcopy(raw))
    extra = {"kind": "uacampus", "root": "datasets/uacampus", "traversals": [{"name": "campus_night", "condition": "night"},
                                                                           {"name": "campus_day", "condition": "day"}]}
    raw["data"]["test_datasets"] = [extra]
    raw["split"]["pairs"][-1] = {"database": "campus_night@region", "query": "campus_day"}
    assert "an evaluation-only dataset has no regions" in _error(raw)


def test_unknown_dataset_kind_lists_the_allowed(raw, tmp_path):
    """The layouts are the reader registry's: an unknown one stops where the data is read and in `caevpr config`,
    naming the key and every layout (params.py does not list them, so that training does not depend on the readers)."""
    from caevpr.config import command
    from caevpr.datasets import registry
    from caevpr.datasets.traversal import DatasetError

    raw["data"]["kind"] = "kitti"
    raw["data"]["root"] = str(tmp_path)
    P = params.parse(raw)
    with pytest.raises(DatasetError, match=r"data\.kind='kitti' .*choose one of robotcar_sdk, robotcar_authors, nordland"):
        registry.open_dataset(P.data)
    assert any("data.kind='kitti'" in m and "vpr_bench" in m for m in command.missing(P))


def test_demo_route_must_fit_the_town(raw):
    raw = copy.deepcopy(raw)
    raw["demo"]["route_m"] = 1e6
    assert "does not fit" in _error(raw)


def test_missing_file(tmp_path):
    with pytest.raises(params.ParamsError, match="not found"):
        params.load(tmp_path / "params.yaml")


def test_cae_widths_must_be_positive_and_unique(raw):
    raw["train"]["d3"] = [0, 128]
    with pytest.raises(ParamsError, match=r"train\.d3 = \[0, 128\]: .*at least 1"):
        parse(raw)
    raw["train"]["d3"] = [32, 128, 32]
    with pytest.raises(ParamsError, match=r"train\.d3 lists \[32\] more than once"):
        parse(raw)


def test_resolution_too_small_for_the_cae_says_what_is_needed(raw):
    raw["features"].update(height=224, width=320)  # EfficientNet-Lite0: a 14x20 map
    with pytest.raises(ParamsError, match=r"224x320 gives efficientnet_lite0 a 14x20 map.*at least 16x10"):
        parse(raw)


def test_unknown_backbone_and_uncached_training_backbone(raw):
    raw["features"]["backbones"] = [{"name": "resnet50"}]
    with pytest.raises(ParamsError, match=r"features\.backbones\.0\.name = 'resnet50'.*'vgg16'"):
        parse(raw)
    raw["features"]["backbones"] = [{"name": "vgg16", "weights": "random"}]
    with pytest.raises(ParamsError, match=r"train\.backbones names 'efficientnet_lite0', which is not in features\.backbones"):
        parse(raw)


def test_report_pair_must_be_a_configured_pair(raw):
    raw["report"]["ablation_pair"] = "night__sun"
    with pytest.raises(ParamsError, match=r"report\.ablation_pair='night__sun' is not a pair"):
        parse(raw)


def test_frame_window_is_an_integer_or_lo_hi(raw):
    raw["split"]["frame_window"] = [-3, 2]
    assert params.parse(copy.deepcopy(raw)).split.frame_window == (-3, 2)
    for bad, said in (([2, 3], "lo <= 0 <= hi"), (-1, ">= 0"), ([1], "lo <= 0 <= hi"), ("two", "integer or [lo, hi]")):
        raw["split"]["frame_window"] = bad
        msg = _error(raw)
        assert "split.frame_window" in msg and said in msg, msg


def test_test_datasets_share_no_traversal_names_and_pairs_stay_within_a_dataset(raw):
    extra = {"kind": "uacampus", "root": "datasets/uacampus", "traversals": [{"name": "night", "condition": "night"},
                                                                           {"name": "day", "condition": "day"}]}
    raw["data"]["test_datasets"] = [extra]
    msg = _error(copy.deepcopy(raw))  # 'night' is also a demo traversal
    assert "traversal names must be unique" in msg and "night" in msg
    extra["traversals"][0]["name"] = "campus_night"
    raw["split"]["pairs"].append({"database": "campus_night", "query": "day"})
    assert params.parse(copy.deepcopy(raw)).data.test_datasets[0].kind == "uacampus"
    raw["split"]["pairs"].append({"database": "sun_cloud", "query": "day"})
    msg = _error(raw)
    assert "split.pairs[5]" in msg and "must come from the same dataset" in msg


def test_traversal_names_must_be_usable_in_file_names(raw):
    raw["data"]["traversals"][0]["name"] = "sun/cloud"
    assert "data.traversals.0.name" in _error(raw)


def test_the_old_single_seed_key_says_what_replaced_it(raw):
    raw["train"].pop("seeds")
    raw["train"]["seed"] = 43
    with pytest.raises(ParamsError, match=r"train.seed: unknown key \(value 43\); replaced by train.seeds"):
        parse(raw, "params.yaml")
    raw["train"].pop("seed")
    raw["train"]["seeds"] = [43, 43]
    with pytest.raises(ParamsError, match=r"train.seeds lists \[43\] more than once"):
        parse(raw, "params.yaml")


def test_extra_runs_are_new_cached_and_listed_with_the_others(raw):
    from caevpr.methods.cae import cae_methods

    b = raw["train"]["backbones"][0]
    raw["train"]["extra"] = [{"backbone": b, "d1": 128, "d2": 128, "d3": 128, "variant": "c1", "seed": 44}]
    P = parse(copy.deepcopy(raw), "params.yaml")
    names = [m.config for m in cae_methods(P, b)]
    assert names[-1] == f"{b}_128-128-128_c1_s44" and len(names) == len(P.train.runs()) == 3
    raw["train"]["extra"].append(dict(raw["train"]["extra"][0]))
    assert "train.extra[1]" in _error(copy.deepcopy(raw)) and "already trained" in _error(copy.deepcopy(raw))
    raw["train"]["extra"] = [{"backbone": b, "d1": 128, "d2": 128, "d3": 32, "variant": "c1", "seed": 43}]
    assert "train.extra[0]" in _error(copy.deepcopy(raw))  # the lists train it already
    raw["train"]["extra"] = [{"backbone": "vgg16", "d1": 8, "d2": 8, "d3": 8, "variant": "c2", "seed": 1}]
    assert "train.extra[0].backbone names 'vgg16', which is not in features.backbones" in _error(raw)


def test_recipe_runs_train_beside_the_extra_ones_with_their_own_settings(raw):
    from caevpr.methods.cae import cae_methods

    b = raw["train"]["backbones"][0]
    raw["train"]["extra"] = [{"backbone": b, "d1": 128, "d2": 128, "d3": 128, "variant": "c1", "seed": 44}]
    authors = {"recipe": "authors", "backbone": b, "d1": 128, "d2": 128, "d3": 128, "variant": "c1", "seed": 43,
               "batch_size": 128, "epochs": 50, "jitter": True}
    raw["train"]["recipes"] = [authors]
    assert "features.jitter_copies is 0" in _error(copy.deepcopy(raw))
    raw["features"]["jitter_copies"] = 2
    P = parse(copy.deepcopy(raw), "params.yaml")  # an extra run and a recipe of the same shape and seed are new CAEs
    methods = cae_methods(P, b)
    assert [m.config for m in methods][-2:] == [f"{b}_128-128-128_c1_s44", f"{b}_128-128-128_c1_authors_s43"]
    assert methods[-1].label == "OursE 128-128-128 c1, authors recipe (4096-d)" and methods[-1].seed == 43
    tp = P.train.recipe_for("authors")
    assert (tp.batch_size, tp.epochs, tp.lr) == (128, 50, P.train.lr) and P.train.recipe_for("") is P.train
    assert P.train.jitters("authors") and not P.train.jitters("")
    raw["train"]["recipes"] = [authors, authors]
    assert "listed twice" in _error(copy.deepcopy(raw))
    raw["train"]["recipes"] = [authors, {**authors, "seed": 44, "epochs": 20}]
    assert "one name, one recipe" in _error(copy.deepcopy(raw))


def test_the_dvc_stages_of_extra_runs_are_those_of_the_matrix():
    """train_extra reuses the train stage's command, deps, params and outs (YAML aliases): one definition."""
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    for key in ("cmd", "deps", "params", "outs", "plots"):
        assert stages["train_extra"]["do"][key] == stages["train"][key]


@pytest.mark.parametrize("config", ["params.yaml", "configs/nordland.yaml", "configs/paper.yaml", "configs/real.yaml"])
def test_every_params_key_a_stage_reads_is_in_each_configuration(config):
    """DVC stops a stage whose `params:` key is missing from params.yaml even where params.py has a default,
    so every configuration the README offers names each key that dvc.yaml's stages read."""
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    keys = {k for s in stages.values() for k in s.get("params", s.get("do", {}).get("params", []))}
    raw = yaml.safe_load((ROOT / config).read_text())
    for key in sorted(keys):
        node = raw
        for part in key.split("."):
            assert isinstance(node, dict) and part in node, f"{config}: {key} is missing (dvc.yaml's stages read it)"
            node = node[part]


@pytest.mark.parametrize("name", ["efficientnet_lite0_128-128-128_c1_s43", "alexnet_caffenet_128-128-128_c1_authors_s44",
                                  "vgg16_8-8-12_c2_last_s45", "alexnet_8-8-12_c2_s43", "efficientnet_lite0_128-128-32_c1"])
def test_a_cae_name_is_formatted_and_parsed_in_one_place(name):
    """Issue 60: the train stage's TrainConfig.name is models/cae_name.CAEName, which parses back to the same parts."""
    from caevpr.models.cae_name import CAEName

    n = CAEName.parse(name)
    assert str(n) == name and CAEName.parse_shape(n.shape, n.backbone) == CAEName(**{**n.__dict__, "seed": None})
    if n.seed is not None:
        assert params.TrainConfig(n.backbone, n.d1, n.d2, n.d3, n.variant, n.seed, n.recipe).name == name
    assert n.plain_c1 == (n.variant == "c1" and not n.recipe)


def test_a_name_that_is_not_a_caes_says_what_one_is():
    from caevpr.models.cae_name import CAEName

    with pytest.raises(ValueError, match=r"not a CAE name \(<backbone>_<d1>-<d2>-<d3>_<variant>.*c1, c2, c2_last"):
        CAEName.parse("alexnet_128-128_c1_s43")


def test_dvc_yaml_spells_each_cae_name_as_cae_name_formats_it():
    """dvc.yaml's templates cannot call CAEName, so they spell the name (`${item.backbone}_${item.d1}-...`) in the train
    stages' cmd and outs: each, filled in with a configuration's values, is that configuration's name."""
    import re

    import yaml

    from conftest import ROOT

    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    item = {"backbone": "alexnet_caffenet", "d1": 8, "d2": 16, "d3": 32, "variant": "c2_last", "seed": 44}
    for stage, recipe in (("train", ""), ("train_extra", ""), ("train_recipe", "authors")):
        body = stages[stage].get("do", stages[stage])
        texts = [body["cmd"], *[next(iter(o)) if isinstance(o, dict) else o for o in body["outs"]]]
        names = {m for t in texts for m in re.findall(r"\$\{item\.backbone\}_[^ /]*?\$\{item\.seed\}", t)}
        assert names, stage
        want = params.TrainConfig(**item, recipe=recipe).name
        for name in names:
            filled = re.sub(r"\$\{item\.(\w+)\}", lambda m: str({**item, "recipe": recipe}[m[1]]), name)
            assert filled == want, (stage, name)
