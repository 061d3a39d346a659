"""Epoch budgets of study profiles (calibration.core.budget)."""

from __future__ import annotations

import pytest

from calibration.core.budget import check_rules, training_epochs

CELL = {"arch": "dstigcn", "loss": "cdf", "split": "leave_one_out", "dataset": "eth"}
RULES = [
    {"arch": "dstigcn", "split": "leave_one_out", "scale": 0.05},
    {"arch": "dstigcn", "scale": 0.25},
]


def test_first_matching_rule_scales_the_model_epochs():
    assert training_epochs(600, None, RULES, CELL) == (30, "30/600")
    in_dist = {**CELL, "split": "in_distribution"}
    assert training_epochs(100, None, RULES, in_dist) == (25, "25/100")


def test_no_rule_or_full_scale_trains_the_full_epochs():
    other = {**CELL, "arch": "vlstm"}
    assert training_epochs(200, None, RULES, other) == (200, "full")
    assert training_epochs(200, None, [{"arch": "vlstm", "scale": 1}], other) == (200, "full")


def test_a_tiny_scale_still_trains_one_epoch():
    assert training_epochs(100, None, [{"scale": 1e-6}], CELL) == (1, "1/100")


def test_max_epochs_overrides_the_rules():
    assert training_epochs(600, 3, RULES, CELL) == (3, "3/600")
    assert training_epochs(2, 3, RULES, CELL) == (3, "full")


@pytest.mark.parametrize(
    "rule, fragment",
    [
        ({"arch": "dstigcn", "scale": 0}, "scale=0 must be a number > 0"),
        ({"arch": "dstigcn", "scale": -1.0}, "scale=-1.0 must be"),
        ({"arch": "dstigcn"}, "scale=None must be"),
        ({"model": "dstigcn", "scale": 0.5}, "unknown keys ['model']"),
    ],
)
def test_bad_rules_get_one_line_each(rule, fragment):
    errors = check_rules([rule])
    assert len(errors) >= 1 and fragment in errors[0]
    assert errors[0].startswith("profile.epoch_scale[0]")


def test_good_rules_pass():
    assert check_rules(RULES) == [] and check_rules(None) == []


def test_reproduce_takes_each_profiles_seeds_and_refuses_unknown_ones():
    from calibration.experiments.stages import parse

    assert parse(["profile=claims"])[:2] == ("claims", "0")
    assert parse(["profile=paper"])[:2] == ("paper", "0,1,2")
    assert parse(["profile=paper", "seeds=4"])[:2] == ("paper", "4")
    with pytest.raises(ValueError, match=r"unknown profile 'fast'; use profile=<one of claims, "):
        parse(["profile=fast"])
    with pytest.raises(ValueError, match=r"seeds='0,x' must be integers"):
        parse(["seeds=0,x"])


def test_every_profile_rule_is_well_formed_and_budget_checks_compose():
    from omegaconf import OmegaConf

    from calibration.core.config import compose_config, training_errors
    from calibration.experiments.stages import cells_of, profile_file

    for name in ("quick", "paper", "claims"):
        profile = profile_file(name)
        assert check_rules(profile["profile"]["epoch_scale"]) == []
        for check in profile["reproduce"]["budget_checks"]:
            cfg = compose_config("study", [*check, f"profile={name}", "profile.epoch_scale=[]"])
            assert OmegaConf.to_container(cfg.profile.epoch_scale) == []
        for sweep in profile["reproduce"]["readings"]:  # every cell of each reading's sweep
            for cell in cells_of(sweep):
                assert not training_errors(compose_config("study", [*cell, f"profile={name}"]))


def test_a_budgeted_cell_trains_its_epochs_and_says_so():
    from calibration.core.config import compose_config
    from calibration.forecasting.fitting import cell_epochs, cell_key, run_tags

    loo = ["model=dstigcn", "loss=cdf", "data=eth", "split=leave_one_out", "profile=claims"]
    cfg = compose_config("train", loo)
    assert cell_epochs(cfg, 600) == (3, "3/600") and run_tags(cfg)["epoch_budget"] == "3/600"
    full = compose_config("train", ["model=vlstm", "loss=nll", "data=hotel", "profile=claims"])
    assert cell_epochs(full, 200) == (200, "full") and run_tags(full)["epoch_budget"] == "full"
    unbudgeted = compose_config("study", [*loo, "profile.epoch_scale=[]"])
    assert cell_key(unbudgeted) != cell_key(compose_config("study", loo))


def test_a_malformed_rule_is_refused_before_training(data_dir, tracking_uri):
    from calibration.core.config import compose_config
    from calibration.forecasting.fitting import train

    cfg = compose_config(
        "train",
        [f"paths.data_dir={data_dir}", "profile=claims", "profile.epoch_scale=[{scale:0}]"],
    )
    with pytest.raises(ValueError, match=r"profile.epoch_scale\[0\].scale=0 must be a number > 0"):
        train(cfg)
