"""What ROS parameter descriptors show about the configuration keys comes from config.py."""
import math

import pytest

from feddpr_core.config import ConfigError, key_constraints, key_descriptions, load_config


def test_every_key_has_its_description_and_the_rule_validation_enforces():
    rules, described = key_constraints(), key_descriptions()
    assert described["env.k_max"] == "K_max"
    assert rules["env.k_max"] == ("must be >= 1", (1.0, math.inf))
    assert rules["ppo.gae_lambda"] == ("must be in [0, 1]", (0.0, 1.0))
    assert rules["ppo.gamma"][1] is None            # (0, 1] is not an inclusive range
    for key, (rule, bounds) in rules.items():
        if bounds is None:
            continue
        low, high = bounds
        if low > -math.inf:                          # the bound is the one enforced
            value = low - 1 if float(low).is_integer() else low - 0.5
            with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
                load_config(overrides={key: int(value) if float(low).is_integer() else value})


def test_an_override_is_one_dotted_key_and_a_yaml_value():
    from feddpr_core.config import parse_override

    assert parse_override("env.k_max=5") == ("env.k_max", 5)
    assert parse_override(" fl.aggregation = median") == ("fl.aggregation", "median")
    assert parse_override("ppo.policy_hidden=[64, 64]") == ("ppo.policy_hidden", [64, 64])
    for bad in ("env.k_max", "k_max=5"):
        with pytest.raises(ConfigError, match="section.key=value"):
            parse_override(bad)


def test_paper_yaml_is_the_one_home_of_every_default():
    """The dataclasses declare no default of their own: every value comes from paper.yaml."""
    import dataclasses

    from feddpr_core.config import SECTIONS, from_nested_dict, to_nested_dict

    for name, cls in SECTIONS.items():
        with_default = [f.name for f in dataclasses.fields(cls)
                        if f.default is not dataclasses.MISSING
                        or f.default_factory is not dataclasses.MISSING]
        assert with_default == [], (name, with_default)
    nested = to_nested_dict(load_config())
    del nested["env"]["k_max"]
    with pytest.raises(ConfigError, match=r"lacks \['env.k_max'\]"):
        from_nested_dict(nested)
