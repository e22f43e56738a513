"""Typed configuration: the paper's Table 2 as one YAML, loaded into frozen dataclasses.

This is the single source of truth for every setting of feddpr. It lives in ``feddpr_core``,
the package every other one depends on (core <- sim <- agents <- server), so every node, the
in-process trainer and the scripts load the same sections from the same file.

- ``load_config(path=None, overrides=())`` reads the packaged defaults (``paper.yaml``),
  merges an optional user YAML and ``section.key=value`` overrides, and validates.
- ``paper.yaml`` is the one home of every default value and of what each key means. The
  dataclasses below hold the keys' types and rules only, so a section is built from a
  complete mapping (``load_config().env`` is the default world).
- Unknown keys, wrong types and out-of-range values raise ``ConfigError`` naming the key
  and what is allowed, before anything starts.
- ``to_flat_dict`` / ``from_flat_dict`` give the dotted names (``env.k_max``) that the ROS
  nodes declare as parameters, so ``--params-file`` and the YAML use the same keys.
"""

from __future__ import annotations

import dataclasses
import json
import math
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

import yaml

DEFAULT_CONFIG_PATH = Path(__file__).with_name("paper.yaml")


class ConfigError(ValueError):
    """A configuration value is unknown, of the wrong type or out of range."""


# key -> the first rule its validation states ("must be >= 1"), recorded as validation runs:
# the one home of each key's constraint, which ROS parameter descriptors show (key_constraints)
_CONSTRAINTS: dict[str, str] = {}


def _require(condition: bool, key: str, message: str) -> None:
    _CONSTRAINTS.setdefault(key, message)
    if not condition:
        raise ConfigError(f"invalid config value for '{key}': {message}")


@dataclass(frozen=True)
class EnvConfig:
    """The UAV-MEC world (paper section 2, Table 2)."""

    map_size_m: float  # L, side of each UAV's square task area
    num_uavs: int  # J
    num_ues: int  # N_UE per task area
    obstacles_min: int  # N_obs drawn uniformly in [min, max] each episode
    obstacles_max: int
    obstacle_radius_min_m: float  # no-fly zones are discs (paper silent on shape/size)
    obstacle_radius_max_m: float
    episode_steps: int  # T
    step_s: float  # delta t
    max_speed_mps: float  # V_max, cap on the speed's norm
    heterogeneity_alpha: float  # alpha in eqs (1)-(3)
    ue_data_per_step_kb: float  # data each UE generates per step
    data_per_service_kb: float  # data processed per served UE per step
    k_max: int  # K_max, UEs served in parallel per UAV
    service_rule: str  # "paper" (50 KB per service) or "backlog"
    reward_task_weight: float  # eq (10)
    reward_energy_weight: float
    reward_aoi_weight: float
    reward_collision_weight: float
    observed_obstacles: int  # nearest no-fly zones in the observation
    ue_layout_seed: int  # UEs are stationary: one layout per task area
    # "fixed": that one layout in every episode (ours, the default: the paper is silent);
    # "per_episode": a fresh layout from each episode's seed, so the held-out evaluation
    # seeds also hold unseen UE layouts (tests generalisation).
    ue_layout: str

    SERVICE_RULES = ("paper", "backlog")
    UE_LAYOUTS = ("fixed", "per_episode")

    def __post_init__(self) -> None:
        _require(self.map_size_m > 0, "env.map_size_m", "must be > 0 m")
        _require(self.num_uavs >= 1, "env.num_uavs", "must be >= 1")
        _require(self.num_ues >= 1, "env.num_ues", "must be >= 1")
        _require(self.obstacles_min >= 0, "env.obstacles_min", "must be >= 0")
        _require(self.obstacles_max >= self.obstacles_min, "env.obstacles_max",
                 f"must be >= env.obstacles_min ({self.obstacles_min})")
        _require(self.obstacle_radius_min_m > 0, "env.obstacle_radius_min_m", "must be > 0 m")
        _require(self.obstacle_radius_max_m >= self.obstacle_radius_min_m,
                 "env.obstacle_radius_max_m", "must be >= env.obstacle_radius_min_m")
        # Obstacles may cover at most half of the area, so UAV starts and UEs stay reachable.
        worst_cover = self.obstacles_max * 3.141592653589793 * self.obstacle_radius_max_m ** 2
        _require(worst_cover <= 0.5 * self.map_size_m ** 2, "env.obstacles_max",
                 f"{self.obstacles_max} no-fly zones of radius {self.obstacle_radius_max_m} m "
                 f"would cover more than half of a {self.map_size_m} m area; lower it")
        _require(self.episode_steps >= 1, "env.episode_steps", "must be >= 1")
        _require(self.step_s > 0, "env.step_s", "must be > 0 s")
        _require(self.max_speed_mps > 0, "env.max_speed_mps", "must be > 0 m/s")
        _require(self.heterogeneity_alpha >= 0, "env.heterogeneity_alpha", "must be >= 0")
        _require(self.ue_data_per_step_kb >= 0, "env.ue_data_per_step_kb", "must be >= 0 KB")
        _require(self.data_per_service_kb > 0, "env.data_per_service_kb", "must be > 0 KB")
        _require(self.k_max >= 1, "env.k_max", "must be >= 1")
        _require(self.service_rule in self.SERVICE_RULES, "env.service_rule",
                 f"{self.service_rule!r} is not one of {list(self.SERVICE_RULES)}")
        _require(self.ue_layout in self.UE_LAYOUTS, "env.ue_layout",
                 f"{self.ue_layout!r} is not one of {list(self.UE_LAYOUTS)}")
        _require(self.observed_obstacles >= 0, "env.observed_obstacles", "must be >= 0")


@dataclass(frozen=True)
class PPOConfig:
    """Local learning (paper section 3.2, Table 2)."""

    policy_hidden: tuple[int, ...]
    value_hidden: tuple[int, ...]
    learning_rate: float  # plain SGD (paper: 5e-4; see docs/learning.md)
    batch_size: int
    epochs: int
    gamma: float
    gae_lambda: float
    max_grad_norm: float
    # "separate": clip policy and value gradients each to max_grad_norm (default, learns);
    # "joint": one clip over both, the literal setting, which barely moves the policy.
    grad_clip_mode: str
    value_coef: float
    normalize_advantages: bool
    kl_target: float
    kl_beta_init: float
    # beta *= factor above 1.1*target, /= factor below target/1.1
    kl_beta_factor: float
    kl_beta_min: float  # bounds as in FedKL's code
    kl_beta_max: float
    clip_ratio: float  # PPO-Clip (FMARL)
    initial_log_std: float
    episodes_per_iteration: int
    # Rewards are multiplied by this before GAE, so the value net fits returns of order 1-10
    # instead of ~10^4 (ours; 1.0 is the literal setting). Reported returns stay unscaled.
    reward_scale: float
    # Evaluation action: "sample" from the Gaussian policy with seeded noise (ours, default)
    # or its "mean" (deterministic; a mean policy gets stuck pushing into no-fly zones).
    eval_action: str
    # The local optimizer: "sgd" (the paper's) or "adam" (ours, presets/learner.yaml), whose
    # moments start at zero every round, as the local model does from the global one.
    optimizer: str
    # Upper bound on the policy's log-std after every step (ours; inf = unbounded, the paper).
    # Unbounded under PPO-Penalty it climbs above 0 (std ~1.15 a_max): docs/learning.md.
    log_std_max: float
    # theta0: "none" (random, the paper) or a scripted policy's name, whose actions the
    # policy is first fitted to (behaviour cloning, feddpr_agents/imitation.py; ours).
    init_from: str
    bc_episodes: int
    bc_epochs: int
    adam_beta1: float
    adam_beta2: float
    adam_eps: float
    # What the policy's output means (feddpr_agents/action_space.py; ours): "acceleration"
    # (the paper's: a fraction of a_j), "velocity" (a velocity command, u * V_max) or
    # "position" (a waypoint in the area, flown to at up to V_max), "dash_residual" (a
    # velocity correction u * V_max to the densest_dash script's command), "dash_detour"
    # (that correction in transit only; the script holds the hover) or "kmax_offset" (a
    # waypoint chosen once an episode, snapped to the best disc of up to K_max UEs near it).
    action_space: str
    # "obstacles": replace an action that would end in, or could not brake before, an
    # observed no-fly disc by the nearest clear one (ours); "none": the paper's.
    shield: str
    # Rounds in which only the value network learns (ours; 0 = the paper's): a policy cloned
    # from a script (init_from) is not moved by the advantages of an untrained critic.
    value_warmup_rounds: int

    GRAD_CLIP_MODES = ("separate", "joint")
    EVAL_ACTIONS = ("sample", "mean")
    OPTIMIZERS = ("sgd", "adam")
    ACTION_SPACES = ("acceleration", "velocity", "position", "dash_residual", "dash_detour",
                     "kmax_offset")
    SHIELDS = ("none", "obstacles")

    def __post_init__(self) -> None:
        _require(len(self.policy_hidden) >= 1 and all(h >= 1 for h in self.policy_hidden),
                 "ppo.policy_hidden", "must be a non-empty list of positive widths")
        _require(len(self.value_hidden) >= 1 and all(h >= 1 for h in self.value_hidden),
                 "ppo.value_hidden", "must be a non-empty list of positive widths")
        _require(self.learning_rate > 0, "ppo.learning_rate", "must be > 0")
        _require(self.batch_size >= 1, "ppo.batch_size", "must be >= 1")
        _require(self.epochs >= 1, "ppo.epochs", "must be >= 1")
        _require(0 < self.gamma <= 1, "ppo.gamma", "must be in (0, 1]")
        _require(0 <= self.gae_lambda <= 1, "ppo.gae_lambda", "must be in [0, 1]")
        _require(self.max_grad_norm > 0, "ppo.max_grad_norm", "must be > 0")
        _require(self.grad_clip_mode in self.GRAD_CLIP_MODES, "ppo.grad_clip_mode",
                 f"{self.grad_clip_mode!r} is not one of {list(self.GRAD_CLIP_MODES)}")
        _require(self.value_coef >= 0, "ppo.value_coef", "must be >= 0")
        _require(self.kl_target > 0, "ppo.kl_target", "must be > 0")
        _require(self.kl_beta_factor > 1, "ppo.kl_beta_factor", "must be > 1")
        _require(0 < self.kl_beta_min <= self.kl_beta_init <= self.kl_beta_max,
                 "ppo.kl_beta_init", "need 0 < kl_beta_min <= kl_beta_init <= kl_beta_max")
        _require(0 < self.clip_ratio < 1, "ppo.clip_ratio", "must be in (0, 1)")
        _require(self.episodes_per_iteration >= 1, "ppo.episodes_per_iteration", "must be >= 1")
        _require(self.reward_scale > 0, "ppo.reward_scale", "must be > 0")
        _require(self.eval_action in self.EVAL_ACTIONS, "ppo.eval_action",
                 f"{self.eval_action!r} is not one of {list(self.EVAL_ACTIONS)}")
        _require(self.optimizer in self.OPTIMIZERS, "ppo.optimizer",
                 f"{self.optimizer!r} is not one of {list(self.OPTIMIZERS)}")
        _require(0 <= self.adam_beta1 < 1 and 0 <= self.adam_beta2 < 1, "ppo.adam_beta1",
                 "adam_beta1 and adam_beta2 must be in [0, 1)")
        _require(self.adam_eps > 0, "ppo.adam_eps", "must be > 0")
        _require(self.initial_log_std <= self.log_std_max, "ppo.log_std_max",
                 "must be >= ppo.initial_log_std")
        _require(self.bc_episodes >= 1 and self.bc_epochs >= 1, "ppo.bc_episodes",
                 "ppo.bc_episodes and ppo.bc_epochs must be >= 1")
        _require(self.action_space in self.ACTION_SPACES, "ppo.action_space",
                 f"{self.action_space!r} is not one of {list(self.ACTION_SPACES)}")
        _require(self.value_warmup_rounds >= 0, "ppo.value_warmup_rounds", "must be >= 0")
        _require(self.shield in self.SHIELDS, "ppo.shield",
                 f"{self.shield!r} is not one of {list(self.SHIELDS)}")


# Options added after results were recorded, with the value that reproduces those results.
# config_hash leaves a key out while it holds this value, so every recorded configuration keeps
# its hash (the job ids of results/ and their resume checks); any other value is hashed.
HASH_NEUTRAL_DEFAULTS: dict[str, Any] = {
    "ppo.optimizer": "sgd", "ppo.adam_beta1": 0.9, "ppo.adam_beta2": 0.999,
    "ppo.adam_eps": 1e-8, "ppo.log_std_max": math.inf, "env.ue_layout": "fixed",
    "ppo.init_from": "none", "ppo.bc_episodes": 20, "ppo.bc_epochs": 20,
    "method.policy_objective": "method", "ppo.action_space": "acceleration",
    "ppo.shield": "none", "ppo.value_warmup_rounds": 0,
    "fl.aggregation": "fedavg", "fl.trim_fraction": 0.2, "fl.byzantine_clients": 1,
    "fl.norm_bound_factor": 2.0, "fl.learner": "ppo",
}


@dataclass(frozen=True)
class FLConfig:
    """Federated rounds (Algorithm 1, Table 2)."""

    rounds: int  # R
    local_iterations: int  # I
    min_clients: int  # clients needed to close a round at its deadline
    round_deadline_s: float  # graph mode: close a round after this wait
    eval_interval: int  # evaluate the global policy every 5 rounds
    eval_episodes: int  # held-out layouts per evaluation
    eval_seed: int  # held-out layouts come from seeds >= this
    seed: int
    # The server's rule (feddpr_server/aggregation.py; ours beside eq. (11)): fedavg (the
    # paper's), norm_bound, median, trimmed_mean, krum, multi_krum.
    aggregation: str
    trim_fraction: float  # trimmed_mean: dropped at each end, per coordinate
    byzantine_clients: int  # krum / multi_krum: the f poisoned clients tolerated
    norm_bound_factor: float  # norm_bound: update norms kept <= this x the median
    # What each client learns and federates (ours): "ppo", the paper's policy, or
    # "target_critic", the linear critic that chooses each UAV's target among candidates
    # (feddpr_agents/target_critic.py; one episode a round, fl.local_iterations fits).
    learner: str

    AGGREGATIONS = ("fedavg", "norm_bound", "median", "trimmed_mean", "krum", "multi_krum")
    LEARNERS = ("ppo", "target_critic")

    @property
    def sends_step_state(self) -> bool:
        """Whether the sim fills fleet_observation's step state (position ... areas).

        Only the target critic plans its own flight from it; for PPO the sim leaves the
        fields empty (building them costs ~20 us a lockstep step, 320 us at a reset).
        """
        return self.learner == "target_critic"

    def __post_init__(self) -> None:
        _require(self.rounds >= 1, "fl.rounds", "must be >= 1")
        _require(self.local_iterations >= 1, "fl.local_iterations", "must be >= 1")
        _require(self.min_clients >= 1, "fl.min_clients", "must be >= 1")
        _require(self.round_deadline_s > 0, "fl.round_deadline_s", "must be > 0 s")
        _require(self.eval_interval >= 1, "fl.eval_interval", "must be >= 1")
        _require(self.eval_episodes >= 1, "fl.eval_episodes", "must be >= 1")
        _require(self.seed >= 0, "fl.seed", "must be >= 0")
        _require(self.aggregation in self.AGGREGATIONS, "fl.aggregation",
                 f"{self.aggregation!r} is not one of {list(self.AGGREGATIONS)}")
        _require(0 <= self.trim_fraction < 0.5, "fl.trim_fraction", "must be in [0, 0.5)")
        _require(self.byzantine_clients >= 0, "fl.byzantine_clients", "must be >= 0")
        _require(self.norm_bound_factor > 0, "fl.norm_bound_factor", "must be > 0")
        _require(self.learner in self.LEARNERS, "fl.learner",
                 f"{self.learner!r} is not one of {list(self.LEARNERS)}")


@dataclass(frozen=True)
class MethodConfig:
    """The FL method and its coefficients (paper sections 3.3 and 4.1)."""

    name: str
    fedprox_mu: float
    mu_local: float
    mu_global_schedule: str  # linear (eq. 16), constant, variance_adaptive
    mu_global_init: float
    mu_global_final: float
    anneal_rounds: int
    # variance_adaptive only: EMA decay of the client-update spread that drives mu_global.
    mu_global_spread_ema: float
    fedkl_sigma_init: float
    fedkl_sigma_target: float
    fedkl_sigma_factor: float
    fedkl_sigma_min: float
    fedkl_sigma_max: float
    fmarl_decay: float
    # The PPO objective: "method" (the method's own: PPO-Clip for FMARL, PPO-Penalty for the
    # others, as the paper's section 4 sets them), or "penalty" / "clip" for every method, so
    # that methods can be compared under one objective (ours).
    policy_objective: str

    MU_GLOBAL_SCHEDULES = ("linear", "constant", "variance_adaptive")
    POLICY_OBJECTIVES = ("method", "penalty", "clip")

    def __post_init__(self) -> None:
        _require(self.fedprox_mu >= 0, "method.fedprox_mu", "must be >= 0")
        _require(self.mu_local >= 0, "method.mu_local", "must be >= 0")
        _require(self.mu_global_init >= 0, "method.mu_global_init", "must be >= 0")
        _require(self.mu_global_final >= 0, "method.mu_global_final", "must be >= 0")
        _require(self.anneal_rounds >= 1, "method.anneal_rounds", "must be >= 1")
        _require(self.policy_objective in self.POLICY_OBJECTIVES, "method.policy_objective",
                 f"{self.policy_objective!r} is not one of {list(self.POLICY_OBJECTIVES)}")
        _require(self.mu_global_schedule in self.MU_GLOBAL_SCHEDULES,
                 "method.mu_global_schedule",
                 f"{self.mu_global_schedule!r} is not one of {list(self.MU_GLOBAL_SCHEDULES)}")
        _require(0 <= self.mu_global_spread_ema < 1, "method.mu_global_spread_ema",
                 "must be in [0, 1)")
        _require(self.mu_global_schedule != "variance_adaptive"
                 or self.mu_global_final <= self.mu_global_init, "method.mu_global_final",
                 "variance_adaptive keeps mu_global in [final, init]: need final <= init")
        _require(self.fedkl_sigma_factor > 1, "method.fedkl_sigma_factor", "must be > 1")
        _require(0 < self.fedkl_sigma_min <= self.fedkl_sigma_init <= self.fedkl_sigma_max,
                 "method.fedkl_sigma_init",
                 "need 0 < fedkl_sigma_min <= fedkl_sigma_init <= fedkl_sigma_max")
        _require(self.fedkl_sigma_target > 0, "method.fedkl_sigma_target", "must be > 0")
        _require(0 < self.fmarl_decay <= 1, "method.fmarl_decay", "must be in (0, 1]")


@dataclass(frozen=True)
class ExperimentConfig:
    env: EnvConfig
    ppo: PPOConfig
    fl: FLConfig
    method: MethodConfig

    @property
    def episodes_per_round(self) -> int:
        """Episodes a round trains: fl.local_iterations x ppo.episodes_per_iteration.

        The target critic flies one episode a round and fits it fl.local_iterations times.
        """
        if self.fl.learner == "target_critic":
            return 1
        return self.fl.local_iterations * self.ppo.episodes_per_iteration

    def __post_init__(self) -> None:
        _require(self.fl.min_clients <= self.env.num_uavs, "fl.min_clients",
                 f"must be <= env.num_uavs ({self.env.num_uavs})")
        if self.fl.aggregation in ("krum", "multi_krum"):
            # every round a Krum rule closes has at least min_clients uploads
            _require(self.fl.min_clients > 2 * self.fl.byzantine_clients + 2,
                     "fl.byzantine_clients", "Krum needs fl.min_clients > 2 f + 2")

    def replace(self, **flat: Any) -> "ExperimentConfig":
        """Copy with dotted overrides.

        For example: ``cfg.replace(**{"env.k_max": 12})``.
        """
        merged = to_flat_dict(self)
        for key, value in flat.items():
            if key not in merged:
                raise ConfigError(f"unknown config key '{key}'; known keys: {sorted(merged)}")
            merged[key] = value
        return from_flat_dict(merged)


SECTIONS: dict[str, type] = {
    "env": EnvConfig, "ppo": PPOConfig, "fl": FLConfig, "method": MethodConfig,
}


def _coerce(key: str, value: Any, annotation: Any) -> Any:
    """Convert a YAML/ROS value to the field's type, or raise naming the key."""
    origin = typing.get_origin(annotation)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"invalid config value for '{key}': expected a list of integers, "
                              f"got {value!r}")
        return tuple(_coerce(key, v, int) for v in value)
    if annotation is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"invalid config value for '{key}': expected true/false, got {value!r}")
    if annotation is int:
        if isinstance(value, bool) or not (isinstance(value, int) or
                                           (isinstance(value, float) and value.is_integer())):
            raise ConfigError(f"invalid config value for '{key}': expected an integer, "
                              f"got {value!r}")
        return int(value)
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"invalid config value for '{key}': expected a number, "
                              f"got {value!r}")
        return float(value)
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"invalid config value for '{key}': expected a string, "
                              f"got {value!r}")
        return value
    raise TypeError(f"unsupported config field type for {key}: {annotation}")


def _build_section(name: str, values: Mapping[str, Any]) -> Any:
    cls = SECTIONS[name]
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in values.items():
        if key not in known:
            raise ConfigError(f"unknown config key '{name}.{key}'; allowed keys in "
                              f"'{name}': {sorted(known)}")
        kwargs[key] = _coerce(f"{name}.{key}", value, hints[key])
    missing = sorted(known - set(kwargs))
    if missing:   # paper.yaml holds every key; only a hand-made mapping can lack one
        raise ConfigError(f"config section '{name}' lacks {[f'{name}.{k}' for k in missing]}"
                          " (load_config merges over paper.yaml, which has every key)")
    return cls(**kwargs)


def from_nested_dict(data: Mapping[str, Any]) -> ExperimentConfig:
    if not isinstance(data, Mapping):
        raise ConfigError(f"config must be a mapping of sections {sorted(SECTIONS)}, got {data!r}")
    for section in data:
        if section not in SECTIONS:
            raise ConfigError(f"unknown config section '{section}'; allowed: {sorted(SECTIONS)}")
        if not isinstance(data[section], Mapping):
            raise ConfigError(f"config section '{section}' must be a mapping")
    return ExperimentConfig(**{name: _build_section(name, data.get(name, {}))
                               for name in SECTIONS})


def to_nested_dict(cfg: ExperimentConfig) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for name in SECTIONS:
        section = getattr(cfg, name)
        out[name] = {f.name: (list(v) if isinstance(v := getattr(section, f.name), tuple) else v)
                     for f in dataclasses.fields(section)}
    return out


def config_json(cfg: ExperimentConfig) -> str:
    """Return the configuration as JSON with flat dotted keys (round_status.config)."""
    return json.dumps({k: list(v) if isinstance(v, tuple) else v
                       for k, v in to_flat_dict(cfg).items()}, sort_keys=True)


def config_differences(cfg: ExperimentConfig, other: Mapping[str, Any],
                       sections: Iterable[str], other_name: str = "the server") -> list[str]:
    """Return the keys of ``sections`` whose values differ between ``cfg`` and ``other``.

    Each entry says both values: "env.k_max: 2 here, 10 at the server".
    """
    wanted = tuple(sections)
    mine = {k: list(v) if isinstance(v, tuple) else v for k, v in to_flat_dict(cfg).items()
            if k.split(".")[0] in wanted}
    theirs = {k: v for k, v in other.items() if k.split(".")[0] in wanted}
    return [f"{key}: {mine.get(key, '(none)')!r} here, {theirs.get(key, '(none)')!r} at "
            f"{other_name}" for key in sorted(set(mine) | set(theirs))
            if mine.get(key) != theirs.get(key)]


def server_config_refusal(cfg: ExperimentConfig, server_config: str | Mapping[str, Any],
                          sections: Iterable[str]) -> str:
    """Return why a node configured as ``cfg`` cannot join the server's run ('' = it can).

    ``server_config`` is the server's configuration as round_status.config carries it (JSON
    of the dotted keys), or that JSON already parsed; '' or {} (a status that does not say)
    refuses nothing.
    """
    if not server_config:
        return ""
    if isinstance(server_config, str):
        server_config = json.loads(server_config)
    differences = config_differences(cfg, server_config, sections)
    if not differences:
        return ""
    return ("this node was started with another configuration than the server's: "
            + "; ".join(differences) + " (start every node with the same parameters)")


def to_flat_dict(cfg: ExperimentConfig) -> dict[str, Any]:
    """Dotted keys (``env.k_max``), the names the ROS nodes declare as parameters."""
    return {f"{s}.{k}": v for s, section in to_nested_dict(cfg).items()
            for k, v in section.items()}


def from_flat_dict(flat: Mapping[str, Any]) -> ExperimentConfig:
    nested: dict[str, dict[str, Any]] = {}
    for key, value in flat.items():
        section, _, name = key.partition(".")
        if not name:
            raise ConfigError(f"config key '{key}' must look like 'section.key'")
        nested.setdefault(section, {})[name] = value
    return from_nested_dict(nested)


def parse_override(text: str) -> tuple[str, Any]:
    """Split ``section.key=value`` (a --set or an override) into the key and its YAML value."""
    key, sep, raw = text.partition("=")
    if not sep or "." not in key:
        raise ConfigError(f"override '{text}' must look like section.key=value")
    return key.strip(), yaml.safe_load(raw)


def _merge(base: dict, extra: Mapping, where: str) -> None:
    for section, values in extra.items():
        if section not in SECTIONS:
            raise ConfigError(f"unknown config section '{section}' in {where}; "
                              f"allowed: {sorted(SECTIONS)}")
        if not isinstance(values, Mapping):
            raise ConfigError(f"config section '{section}' in {where} must be a mapping")
        base.setdefault(section, {}).update(values)


def load_config(path: str | Path | None = None,
                overrides: Iterable[str] | Mapping[str, Any] = ()) -> ExperimentConfig:
    """Load packaged defaults <- optional YAML file <- overrides; validated."""
    with open(DEFAULT_CONFIG_PATH, encoding="utf-8") as fh:
        data: dict = yaml.safe_load(fh) or {}
    if path is not None:
        try:
            with open(path, encoding="utf-8") as fh:
                user = yaml.safe_load(fh) or {}
        except OSError as exc:
            raise ConfigError(f"cannot read config file {path}: {exc}") from exc
        except yaml.YAMLError as exc:
            raise ConfigError(f"config file {path} is not valid YAML: {exc}") from exc
        if not isinstance(user, Mapping):
            raise ConfigError(f"config file {path} must hold a mapping of sections")
        _merge(data, user, str(path))
    items = (overrides.items() if isinstance(overrides, Mapping)
             else map(parse_override, overrides))
    flat = to_flat_dict(from_nested_dict(data))
    for key, value in items:
        if key not in flat:
            raise ConfigError(f"unknown config key '{key}'; known keys: {sorted(flat)}")
        flat[key] = value
    return from_flat_dict(flat)


def key_descriptions() -> dict[str, str]:
    """Return each key's comment in the packaged paper.yaml: {"env.k_max": "K_max", ...}.

    That comment is the one place that says what a key means (ROS parameter descriptors show
    it).
    """
    out: dict[str, str] = {}
    section = None
    with open(DEFAULT_CONFIG_PATH, encoding="utf-8") as fh:
        for line in fh:
            body, _, comment = line.partition("#")
            if not body.strip():
                continue
            if not body.startswith(" "):
                section = body.split(":", 1)[0].strip()
                continue
            key = body.split(":", 1)[0].strip()
            out[f"{section}.{key}"] = comment.strip()
    return out


_NUMBER = r"(-?[0-9.]+(?:e-?[0-9]+)?)"


def key_constraints() -> dict[str, tuple[str, tuple[float, float] | None]]:
    """Return each key's rule as validation states it, with its inclusive numeric bounds.

    {"env.k_max": ("must be >= 1", (1, inf)), "ppo.gamma": ("must be in (0, 1]", None), ...}:
    the bounds are given only where the rule is an inclusive range of numbers (a strict or
    relative rule stays in words).
    """
    import re

    _CONSTRAINTS.clear()
    load_config()                      # validating the defaults states every rule once
    out = {}
    for key, rule in _CONSTRAINTS.items():
        bounds = None
        if m := re.fullmatch(rf"must be >= {_NUMBER}(?: \S+)?", rule):
            bounds = (float(m[1]), math.inf)
        elif m := re.fullmatch(rf"must be in \[{_NUMBER}, {_NUMBER}\](?: \S+)?", rule):
            bounds = (float(m[1]), float(m[2]))
        out[key] = (rule, bounds)
    return out


PRESETS_DIR = Path(__file__).resolve().parent / "presets"


def preset_path(name: str) -> Path:
    """Return the packaged preset ``name``.

    That is presets/<name>.yaml, merged over paper.yaml when used.
    """
    path = PRESETS_DIR / f"{name}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in PRESETS_DIR.glob("*.yaml"))
        raise ConfigError(f"unknown preset {name!r}; known: {known}")
    return path


def preset_overrides(name: str) -> dict[str, Any]:
    """Return the preset's keys as dotted overrides ({"ppo.optimizer": "adam", ...}), validated."""
    with open(preset_path(name), encoding="utf-8") as fh:
        nested = yaml.safe_load(fh) or {}
    load_config(preset_path(name))                   # refuses an invalid preset here
    return {f"{section}.{key}": value for section, values in nested.items()
            for key, value in values.items()}


def save_config(cfg: ExperimentConfig, path: str | Path) -> None:
    Path(path).write_text(yaml.safe_dump(to_nested_dict(cfg), sort_keys=False), encoding="utf-8")
