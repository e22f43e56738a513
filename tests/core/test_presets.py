"""The presets under feddpr_core/presets load over paper.yaml and change what they say."""
from pathlib import Path

import pytest

from feddpr_core.config import ConfigError, load_config, preset_overrides
from feddpr_core.hashing import config_hash

PRESETS = Path(__file__).resolve().parents[2] / "ros2_ws/src/feddpr_core/feddpr_core/presets"


@pytest.mark.parametrize("preset", sorted(p.name for p in PRESETS.glob("*.yaml")))
def test_every_preset_loads_and_changes_the_configuration(preset):
    cfg = load_config(PRESETS / preset)
    assert config_hash(cfg) != config_hash(load_config())


def test_the_learner_preset_is_the_measured_best_learner():
    cfg = load_config(PRESETS / "learner.yaml")
    assert (cfg.method.policy_objective, cfg.ppo.optimizer, cfg.ppo.learning_rate,
            cfg.ppo.episodes_per_iteration, cfg.ppo.action_space, cfg.ppo.shield,
            cfg.ppo.initial_log_std) == ("clip", "adam", 3e-4, 2, "velocity", "obstacles", -1.5)
    assert cfg.fl.eval_episodes == 10                 # judged on the ten held-out layouts
    assert cfg.method.name == "feddpr" and cfg.env == load_config().env   # the paper's world


def test_preset_overrides_are_the_preset_file_as_dotted_keys():
    over = preset_overrides("learner")
    assert load_config(None, over) == load_config(PRESETS / "learner.yaml")
    with pytest.raises(ConfigError, match="unknown preset 'lerner'.*learner"):
        preset_overrides("lerner")
