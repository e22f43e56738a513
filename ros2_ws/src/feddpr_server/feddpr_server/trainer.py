"""Algorithm 1 in one process: J batched clients, the server's RoundState, outputs, resume.

``run_training(cfg, out_dir)`` plays both sides of the protocol with the same cores the ROS
graph uses: the clients are one batched ``LocalTrainer`` (client ids 0..J-1) on one
``FleetWorld``; every upload goes through ``RoundState.submit`` (same validation and checksum
as over the graph); aggregation, mu_global schedule and byte accounting are RoundState's.

Round r (global model theta^(r)):
1. evaluate theta^(r) if r % fl.eval_interval == 0 (so round 0 is evaluated before training);
2. offer theta^(r) to every client; each runs I local iterations, iteration i resetting the
   world with episode_seed(fl.seed, r * I + i) (times ppo.episodes_per_iteration, see
   ``feddpr_agents.client.episode_seeds_for``) and calling ``update()``;
3. upload (n_j, theta_j) through ``submit``; close the round -> theta^(r+1);
4. append CSV row r; write the CSV, the checkpoint (atomic) and the summary (complete:
   false) -- after every round, or at most every ``checkpoint_interval_s`` (10 s in
   ``run_training``) and always before a stop and after the last round; report.
After round R-1: evaluate theta^(R) (row R), write the models, then the summary with
``complete: true`` -- the summary is written last, so ``complete`` marks a finished run.

Resume: the checkpoint after round r holds everything the rest of the run depends on (theta,
schedule state, the clients' persistent method state and noise generators, metrics rows,
byte counters, wall time), so a run stopped after any round and resumed ends with the same
final-model hash and byte-identical metrics CSV as an uninterrupted one.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import torch

from feddpr_core import numerics
from feddpr_core.config import ExperimentConfig, load_config, save_config
from feddpr_core.hashing import config_hash, model_hash, param_checksum
from feddpr_core.uav_ids import fleet_uav_ids, row_of
from feddpr_sim import native
from feddpr_sim.step_state import step_state
from feddpr_sim.world import FleetWorld

from feddpr_agents import learners

from .checkpoint import RunPaths, load_checkpoint, save_checkpoint, save_model
from .metrics import MetricsLog, eval_row, read_summary, write_summary
from .rounds import RoundState
from .schedules import make_schedule

CHECKPOINT_FORMAT = "feddpr-run"
TRAIN_SUMMARY_WINDOW = 100   # the paper averages its Fig. 4/5 points over the last 100 rounds


class StopTraining(Exception):
    """Raise from the progress callback to stop after the current round (checkpoint kept)."""


class TrainingError(RuntimeError):
    """A run cannot continue (uploads refused below min_clients, foreign run directory)."""


@dataclass(frozen=True)
class Progress:
    """What the progress callback receives after each round."""

    round: int                  # the round just closed (0-based)
    rounds_total: int
    mu_global: float            # the coefficient that round trained with
    ee: float                   # train metrics of the round's local rollouts (fleet mean)
    aoi: float
    reward: float
    eval_ee: float | None       # evaluation of theta^(round) if this was an eval round
    eval_aoi: float | None
    eval_reward: float | None
    elapsed_s: float            # wall time of the whole run so far (all sessions)
    eta_s: float                # estimated wall time left, from this session's pace (nan: none)

    def line(self) -> str:
        """Return the one progress line of a run, in process or over the graph."""
        evaluation = "" if self.eval_reward is None else (
            f" | eval EE {self.eval_ee:.3f} Kbit/J AoI {self.eval_aoi:.2f} s reward "
            f"{self.eval_reward:.1f}")
        eta = "" if not math.isfinite(self.eta_s) else f", ETA {self.eta_s:.0f} s"
        return (f"round {self.round + 1}/{self.rounds_total} mu_global {self.mu_global:.2e} | "
                f"train EE {self.ee:.3f} Kbit/J AoI {self.aoi:.2f} s reward {self.reward:.1f}"
                f"{evaluation} | {self.elapsed_s:.0f} s{eta}")


def default_run_dir(environ: Mapping[str, str] | None = None) -> Path:
    """Return where a server started without ``out_dir`` writes, never the caller's cwd.

    That is ``$ROS_HOME/feddpr/runs/graph`` (ROS_HOME defaults to ~/.ros, as ROS 2's own logs
    do).
    """
    environ = os.environ if environ is None else environ
    ros_home = environ.get("ROS_HOME") or str(Path(environ.get("HOME") or Path.home()) / ".ros")
    return Path(ros_home).expanduser() / "feddpr" / "runs" / "graph"


_LOCKED_RUNS: dict[str, int] = {}      # run directory -> this process's locked descriptor


def lock_run_directory(root: Path) -> None:
    """Lock the run directory itself (flock): one run per directory at a time.

    A run of another process in the same directory (a second server, a second ``train``)
    is refused; the lock goes with the process, however it ends, and leaves no file behind.
    The same process may open the directory again (an in-process resume).
    """
    import fcntl

    key = str(root.resolve())
    if key in _LOCKED_RUNS:
        return
    fd = os.open(root, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise TrainingError(f"{root} is in use by another run (another process holds its "
                            "lock): one server per run directory; stop it, or use another "
                            "--out") from None
    _LOCKED_RUNS[key] = fd


def unlock_run_directory(root: Path) -> None:
    fd = _LOCKED_RUNS.pop(str(root.resolve()), None)
    if fd is not None:
        os.close(fd)             # closing the descriptor releases the flock


def eval_seeds(cfg: ExperimentConfig) -> list[int]:
    """Held-out layouts: fl.eval_seed + k for k < fl.eval_episodes."""
    return [cfg.fl.eval_seed + k for k in range(cfg.fl.eval_episodes)]


def evaluate_global(cfg: ExperimentConfig, layout: Any, params: np.ndarray) -> dict[str, Any]:
    """Evaluate one model on every UAV's area; returns the metrics dict of ``eval_row``."""
    return _eval_dict(learners.evaluate(cfg, layout, params, eval_seeds(cfg)))


def _get(obj: Any, *names: str) -> Any:
    for name in names:
        if isinstance(obj, dict) and name in obj:
            return obj[name]
        if hasattr(obj, name):
            return getattr(obj, name)
    raise KeyError(f"evaluation result has none of {names}")


def _eval_dict(result: Any) -> dict[str, Any]:
    """Normalize ``evaluate``'s result to {ee, aoi, aoi_all, reward, <m>_per_uav}."""
    fleet = _get(result, "fleet")
    per_uav = _get(result, "per_uav")
    return {
        "ee": float(_get(fleet, "energy_efficiency_kbits_per_j", "ee")),
        "aoi": float(_get(fleet, "avg_aoi_s", "aoi")),
        "aoi_all": float(_get(fleet, "avg_aoi_all_s", "aoi_all")),
        "reward": float(_get(fleet, "cumulative_reward", "reward")),
        "ee_per_uav": np.asarray(_get(per_uav, "energy_efficiency_kbits_per_j", "ee"),
                                 dtype=np.float64).tolist(),
        "aoi_per_uav": np.asarray(_get(per_uav, "avg_aoi_s", "aoi"), dtype=np.float64).tolist(),
        "reward_per_uav": np.asarray(_get(per_uav, "cumulative_reward", "reward"),
                                     dtype=np.float64).tolist(),
    }


def _is_eval_round(cfg: ExperimentConfig, r: int) -> bool:
    return r % cfg.fl.eval_interval == 0 or r == cfg.fl.rounds


class FederatedRun:
    """The server's side of one run: its RoundState and its directory (files, resume).

    ``begin`` / ``evaluation_for`` / ``record_round`` / ``finish``, step by step: the ROS
    server node drives them from its services (the agents train elsewhere), ``InProcessRun``
    from its own clients. It builds no world and no clients.
    """

    def __init__(self, cfg: ExperimentConfig, out_dir: Path,
                 progress: Callable[[Progress], Any] | None,
                 checkpoint_interval_s: float = 0.0,
                 initial_params: np.ndarray | None = None) -> None:
        if not checkpoint_interval_s >= 0.0:
            raise ValueError(f"checkpoint_interval_s must be >= 0, got {checkpoint_interval_s}")
        self.cfg = cfg
        self.paths = RunPaths(out_dir)
        self.progress = progress
        # Files (CSV, checkpoint, partial summary) after every round when 0, else at most
        # this often, and always before a stop and at the end (see record_round).
        self.checkpoint_interval_s = float(checkpoint_interval_s)
        self._files_round = -1                       # last round the files reflect
        self._files_written_at = time.perf_counter()
        self.config_hash = config_hash(cfg)
        # which machines can give these bits
        self.numerics = numerics.fingerprint(native.step_kind())
        self.num_uavs = cfg.env.num_uavs
        self.layout = learners.model_layout(cfg)
        # theta^(0): the configuration's initialisation, or a trained model to go on from
        # (online training with vehicles in the loop starts from the deployed model)
        if initial_params is None:
            theta0 = learners.initial_parameters(cfg, self.layout)
        elif np.shape(initial_params) != (self.layout.total_size,):
            raise TrainingError(f"the initial model has {np.size(initial_params)} parameters; "
                                f"this configuration's model has {self.layout.total_size}")
        else:
            theta0 = np.asarray(initial_params, dtype=np.float32)
        self.rounds = RoundState.from_config(cfg, theta0, make_schedule(cfg.method))
        self._round_start_global = np.array(self.rounds.global_params)   # theta^(next round)
        self.log = MetricsLog(self.paths.metrics, self.num_uavs)
        self.next_round = 0
        self.local_params: np.ndarray | None = None   # theta_j after the last round trained
        self.initial_eval: dict[str, Any] | None = None
        self.refused: list[dict[str, Any]] = []
        self.episodes_done = 0
        self.wall_before_s = 0.0                     # wall time of earlier sessions
        self.session_start = time.perf_counter()
        self.session_first_round = 0

    # ---- persistence ----------------------------------------------------------------------
    def wall_time_s(self) -> float:
        return self.wall_before_s + (time.perf_counter() - self.session_start)

    def checkpoint_state(self) -> dict[str, Any]:
        return {
            "format": CHECKPOINT_FORMAT, "config_hash": self.config_hash,
            "method": self.cfg.method.name, "next_round": self.next_round,
            "round_state": self.rounds.state_dict(),
            "local_params": self.local_params, "metrics_rows": self.log.state(),
            "initial_eval": self.initial_eval, "refused_uploads": self.refused,
            "episodes_done": self.episodes_done, "wall_time_s": self.wall_time_s(),
        }

    def restore(self, state: dict[str, Any]) -> None:
        if state.get("format") != CHECKPOINT_FORMAT:
            raise TrainingError(f"{self.paths.checkpoint} is not a feddpr run checkpoint")
        if state["config_hash"] != self.config_hash:
            raise TrainingError(
                f"{self.paths.root} holds a run with a different configuration (config hash "
                f"{state['config_hash'][:12]} vs {self.config_hash[:12]}); use another output "
                "directory or resume=False to start over")
        self.rounds.load_state_dict(state["round_state"])
        self._round_start_global = np.array(self.rounds.global_params)
        self.next_round = int(state["next_round"])
        self.local_params = state["local_params"]
        self.log.load_state(state["metrics_rows"])
        self.initial_eval = state["initial_eval"]
        self.refused = list(state["refused_uploads"])
        self.episodes_done = int(state["episodes_done"])
        self.wall_before_s = float(state["wall_time_s"])
        self.session_start = time.perf_counter()
        self.session_first_round = self.next_round

    def clear_outputs(self) -> None:
        for path in (self.paths.checkpoint, self.paths.metrics, self.paths.summary):
            path.unlink(missing_ok=True)
        if self.paths.models.exists():
            shutil.rmtree(self.paths.models)

    def summary(self, complete: bool, final_eval: dict[str, Any] | None) -> dict[str, Any]:
        rows = [row for row in self.log.rows if row.get("train_ee") is not None
                or row.get("train_reward") is not None]
        window = rows[-TRAIN_SUMMARY_WINDOW:]

        def mean(key: str) -> float | None:
            values = [row[key] for row in window if row.get(key) is not None]
            return float(np.mean(values)) if values else None

        down, up = self.rounds.total_bytes_down, self.rounds.total_bytes_up
        return {
            "complete": complete, "method": self.cfg.method.name, "seed": self.cfg.fl.seed,
            "config_hash": self.config_hash, "param_count": self.layout.total_size,
            "num_uavs": self.num_uavs, "mu_global_schedule": self.cfg.method.mu_global_schedule,
            "rounds_total": self.cfg.fl.rounds, "rounds_completed": self.next_round,
            "bytes_down": down, "bytes_up": up, "bytes_total": down + up,
            "bytes_per_model_copy": 4 * self.layout.total_size,
            "wall_time_s": self.wall_time_s(),
            "final_model_sha256": model_hash(self.rounds.global_params),
            "uav_model_sha256": (None if self.local_params is None
                                 else [model_hash(p) for p in self.local_params]),
            "initial_eval": self.initial_eval, "final_eval": final_eval,
            "train_last_rounds": {"rounds": len(window), "ee": mean("train_ee"),
                                  "aoi": mean("train_aoi"), "reward": mean("train_reward")},
            "refused_uploads": self.refused, "episodes_done": self.episodes_done,
            "torch_version": torch.__version__,
            "numerics": self.numerics,
        }

    @staticmethod
    def train_metrics(episode_metrics: list) -> dict[str, float]:
        """Fleet metrics of a round's local rollouts: the mean over its episodes."""
        return {
            "ee": float(np.mean([m.energy_efficiency_kbits_per_j for m in episode_metrics])),
            "aoi": float(np.mean([m.avg_aoi_s for m in episode_metrics])),
            "reward": float(np.mean([m.cumulative_reward for m in episode_metrics])),
        }

    def report(self, r: int, mu: float, train: dict[str, float],
               evaluation: dict[str, Any] | None) -> None:
        if self.progress is None:
            return
        done_here = r + 1 - self.session_first_round
        pace = (time.perf_counter() - self.session_start) / max(done_here, 1)
        self.progress(Progress(
            round=r, rounds_total=self.cfg.fl.rounds, mu_global=mu, ee=train["ee"],
            aoi=train["aoi"], reward=train["reward"],
            eval_ee=None if evaluation is None else evaluation["ee"],
            eval_aoi=None if evaluation is None else evaluation["aoi"],
            eval_reward=None if evaluation is None else evaluation["reward"],
            elapsed_s=self.wall_time_s(), eta_s=pace * (self.cfg.fl.rounds - r - 1)))

    # ---- the run --------------------------------------------------------------------------
    # Step by step. ``InProcessRun.execute`` drives it in process; the ROS server node drives
    # the same steps from its services, so both write the same files.
    def begin(self, resume: bool) -> dict[str, Any] | None:
        """Open the run directory: resume or start over.

        Returns the summary of a run that is already complete (nothing left to do), else None;
        ``next_round`` is where to go on.
        """
        paths = self.paths
        try:
            paths.root.mkdir(parents=True, exist_ok=True)
            lock_run_directory(paths.root)
        except OSError as exc:
            raise TrainingError(f"cannot write the run directory {paths.root}: "
                                f"{exc.strerror or exc}") from exc
        if resume and paths.summary.exists() and not paths.checkpoint.exists():
            previous = read_summary(paths.summary)
            if previous.get("complete"):
                if previous.get("config_hash") == self.config_hash:
                    return previous
                raise TrainingError(f"{paths.root} holds a finished run of another "
                                    "configuration; refusing to overwrite it (resume=False "
                                    "starts over)")
            # else: stopped before its first checkpoint -- nothing to resume, start over
        if resume and paths.checkpoint.exists():
            self.restore(load_checkpoint(paths.checkpoint))
            if paths.summary.exists():
                previous = read_summary(paths.summary)
                if previous.get("complete") and previous.get("config_hash") == self.config_hash:
                    return previous
        else:
            self.clear_outputs()
        try:
            save_config(self.cfg, paths.config)
            write_summary(paths.summary, self.summary(False, None))
        except OSError as exc:
            raise TrainingError(f"cannot write the run directory {paths.root}: "
                                f"{exc.strerror or exc}") from exc
        return None

    def evaluation_for(self, r: int) -> dict[str, Any] | None:
        """Evaluate theta^(r) if r is an evaluation round (round 0 always is)."""
        if not _is_eval_round(self.cfg, r):
            return None
        evaluation = evaluate_global(self.cfg, self.layout, self.rounds.global_params)
        if r == 0:
            self.initial_eval = evaluation
        return evaluation

    def record_round(self, r: int, result: Any, train: dict[str, float],
                     evaluation: dict[str, Any] | None, local_params: np.ndarray) -> None:
        """Record round r: its CSV row, checkpoint and summary, then the progress report.

        The progress report may raise StopTraining.

        With ``checkpoint_interval_s`` > 0 the files are written only when that much time has
        passed since they last were (they cost ~14 ms a round, ~5% of an in-process round:
        the checkpoint's digest, zip and fsync, the summary's model hashes, the CSV), and
        by ``write_files`` before a stop and at the end. A run killed outright (SIGKILL,
        power loss) then resumes from at most that many seconds back, to the same results.
        """
        self.local_params = local_params
        start = np.asarray(self._round_start_global, dtype=np.float64)
        drift = [float(np.linalg.norm(np.asarray(local_params[row_of(u)], dtype=np.float64)
                                      - start)) for u in result.participants]
        self.log.append({
            "round": r, "mu_global": result.mu_global, "participants": result.participants,
            "bytes_down": result.bytes_down, "bytes_up": result.bytes_up,
            "train_ee": train["ee"], "train_aoi": train["aoi"],
            "train_reward": train["reward"],
            "local_drift": float(np.mean(drift)) if drift else float("nan"),
            "global_step": float(np.linalg.norm(
                np.asarray(result.global_params, dtype=np.float64) - start)),
            **eval_row(evaluation)})
        self._round_start_global = np.array(result.global_params)   # theta^(r+1)
        self.next_round = r + 1
        if (self.checkpoint_interval_s == 0.0 or time.perf_counter() - self._files_written_at
                >= self.checkpoint_interval_s):
            self.write_files()
        self.report(r, result.mu_global, train, evaluation)

    def write_files(self) -> None:
        """Bring the CSV, the checkpoint and the partial summary up to the last closed round.

        Only between rounds: mid-round state is never written.
        """
        if self._files_round == self.next_round - 1:
            return
        self.log.write()
        save_checkpoint(self.paths.checkpoint, self.checkpoint_state())
        write_summary(self.paths.summary, self.summary(False, None))
        self._files_round = self.next_round - 1
        self._files_written_at = time.perf_counter()

    def finish(self) -> dict[str, Any]:
        """Evaluate theta^(R) (row R), write the models, then the complete summary."""
        final_eval = evaluate_global(self.cfg, self.layout, self.rounds.global_params)
        rows = [row for row in self.log.rows if row["round"] != self.cfg.fl.rounds]
        self.log.load_state(rows + [{"round": self.cfg.fl.rounds, **eval_row(final_eval)}])
        self.write_models()
        self.log.write()
        summary = self.summary(True, final_eval)
        write_summary(self.paths.summary, summary)   # last: complete == true commits the run
        return summary

    def write_models(self) -> None:
        meta = {"method": self.cfg.method.name, "round": self.cfg.fl.rounds,
                "config_hash": self.config_hash}
        save_model(self.paths.global_model(), self.rounds.global_params, self.layout,
                   kind="global", **meta)
        if self.local_params is not None:
            for uav, params in enumerate(self.local_params, start=1):
                save_model(self.paths.uav_model(uav), params, self.layout, kind="uav",
                           uav=uav, **meta)


class InProcessRun(FederatedRun):
    """Algorithm 1 in one process: a ``FederatedRun`` plus the world and every client.

    The clients (one batched ``LocalTrainer``, ids 0..J-1) fly one ``FleetWorld``; their
    state (method state, noise generators) goes into the checkpoint with the server's.
    ``poisoning`` (an ``attacks.Poisoning``) rewrites some UAVs' uploads, to test the
    aggregation rules.
    """

    def __init__(self, cfg: ExperimentConfig, out_dir: Path,
                 progress: Callable[[Progress], Any] | None,
                 checkpoint_interval_s: float = 0.0, poisoning: Any = None) -> None:
        super().__init__(cfg, out_dir, progress, checkpoint_interval_s)
        self.poisoning = poisoning
        self.world = FleetWorld(cfg.env)
        self.clients = learners.make_trainer(cfg, self.layout, range(self.num_uavs), cfg.fl.seed)

    def checkpoint_state(self) -> dict[str, Any]:
        return {**super().checkpoint_state(), "clients": self.clients.state_dict()}

    def restore(self, state: dict[str, Any]) -> None:
        super().restore(state)
        self.clients.load_state_dict(state["clients"])

    def train_round(self, r: int) -> tuple[Any, dict[str, float]]:
        cfg, rounds, clients = self.cfg, self.rounds, self.clients
        for uav in fleet_uav_ids(self.num_uavs):
            rounds.offer_global(uav)   # counts one model copy down per client
        # A writable copy: the trainer hands it to torch, which wants writable buffers.
        clients.start_round(r, np.array(rounds.global_params), rounds.mu_global)
        episode_metrics = []
        wants_state = getattr(clients, "wants_step_state", False)   # the target critic
        for seeds in learners.round_episode_seeds(cfg, r):
            for seed in seeds:
                obs = self.world.reset(seed)
                if wants_state:
                    clients.take_step_state(step_state(self.world))
                done = False
                while not done:
                    step = self.world.step(clients.act(obs))
                    if wants_state:
                        clients.take_step_state(step_state(self.world, step.info))
                    clients.observe(step.reward, step.done)
                    obs, done = step.obs, bool(step.done)
                episode_metrics.append(self.world.episode_metrics().fleet)
                self.episodes_done += 1
            clients.update()
        params, counts = clients.local_params(), clients.num_samples()
        for uav in fleet_uav_ids(self.num_uavs):
            upload, count = params[row_of(uav)], int(counts[row_of(uav)])
            if self.poisoning is not None:
                upload, count = self.poisoning.apply(uav, upload, count)
            accepted, reason = rounds.submit(uav, r, count, upload, param_checksum(upload))
            if not accepted:
                self.refused.append({"round": r, "uav": uav, "reason": reason})
        # In process nobody can upload later: an incomplete round is closed at its deadline.
        deadline = rounds.opened_at_s + rounds.round_deadline_s
        if not rounds.ready_to_close(deadline):
            reasons = [f["reason"] for f in self.refused if f["round"] == r]
            raise TrainingError(f"round {r}: only {len(rounds.uploaded_clients)} uploads "
                                f"accepted, fl.min_clients is {rounds.min_clients}; refused: "
                                f"{reasons}")
        result = rounds.close_round(None if not rounds.missing_clients else deadline)
        self.local_params = params
        train = self.train_metrics(episode_metrics)
        return result, train

    def execute(self, resume: bool) -> dict[str, Any]:
        finished = self.begin(resume)
        if finished is not None:
            return finished
        for r in range(self.next_round, self.cfg.fl.rounds):
            evaluation = self.evaluation_for(r)
            result, train = self.train_round(r)
            try:
                self.record_round(r, result, train, evaluation, self.local_params)
            except StopTraining:
                self.write_files()
                return self.summary(False, None)
        self.write_files()   # the checkpoint after the last round, as with every-round files
        return self.finish()


# In process a round takes ~0.3 s, so the files are brought up to date every 10 s: a run
# interrupted mid-round (Ctrl-C, SIGTERM, SIGKILL) resumes from at most 10 s back; a
# StopTraining from the progress callback writes them first and loses nothing.
INPROCESS_CHECKPOINT_INTERVAL_S = 10.0


def run_training(cfg: ExperimentConfig, out_dir: str | Path, resume: bool = True,
                 progress: Callable[[Progress], Any] | None = None,
                 checkpoint_interval_s: float = INPROCESS_CHECKPOINT_INTERVAL_S,
                 poisoning: Any = None) -> dict[str, Any]:
    """Run (or resume) Algorithm 1 for ``cfg.method`` into ``out_dir``; returns the summary.

    With ``resume`` an existing checkpoint of the same configuration is continued (a finished
    run returns its summary at once); without it the directory's outputs are replaced.
    ``progress(Progress)`` is called after every round; raising ``StopTraining`` there stops
    cleanly after that round's checkpoint. ``checkpoint_interval_s`` (0 = every round): see
    ``FederatedRun.record_round``. ``poisoning`` (an ``attacks.Poisoning``) rewrites
    some UAVs' uploads, to test the aggregation rules.
    """
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(1)   # one thread: reproducible sums and no oversubscription
    try:
        return InProcessRun(cfg, Path(out_dir), progress, checkpoint_interval_s,
                            poisoning).execute(resume)
    finally:
        unlock_run_directory(Path(out_dir))
        torch.set_num_threads(previous_threads)


def print_progress(p: Progress) -> None:
    print(p.line(), flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Run Algorithm 1 in one process.")
    parser.add_argument("--config", type=Path, default=None, help="YAML over paper.yaml")
    parser.add_argument("--out", type=Path, required=True, help="run directory")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE", help="override, e.g. --set fl.rounds=10")
    parser.add_argument("--no-resume", action="store_true", help="start over in --out")
    args = parser.parse_args(argv)
    cfg = load_config(args.config, args.overrides)
    summary = run_training(cfg, args.out, resume=not args.no_resume, progress=print_progress)
    print(f"{'complete' if summary['complete'] else 'stopped'}: final model "
          f"{summary['final_model_sha256']}, {summary['bytes_total']} bytes, "
          f"{summary['wall_time_s']:.1f}s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
