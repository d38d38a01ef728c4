"""`train`: one IPPO / MAPPO / WM-MAPPO / WM-local run with SB3's PPO, resumable, into one folder.

The run folder's format (config.json, model zips, value statistics) is `sb3_ext.runs`. The PPO
object is always `sb3_ext.normalizing_ppo.NormalizingPPO`: SB3's PPO, plus the rollout-buffer
hook of ``value_norm`` and ``advantage_normalization`` when they ask for it (with the defaults
it trains exactly as SB3's ``PPO``).

Resuming (``resume=True``, the default): when out_dir already holds config.json and a model or
checkpoint, the one with the most steps is continued to ``total_steps`` (SB3's
``reset_num_timesteps=False``, same TensorBoard run). The stored config must equal the new one
except for `RESUMABLE_FIELDS`; anything else (another algorithm, another number of agents or
agent mix, other hyper-parameters, another encoder file) raises `ValueError` before any
training. The PPO
object is built from the run's own config exactly as a fresh run builds it, then given the
zip's weights and optimizer state (``torch.load(weights_only=True)``) and its ``num_timesteps``
and ``_n_updates`` (plain JSON of "data"); this trains bit-identically to SB3's ``PPO.load``
(tested, with ValueNorm too, whose statistics are part of the weights). config.json is then
rewritten with the new values and a "resumes" entry (model, step count, provenance). Resumed
scenes start from seed ``seed + num_timesteps`` so that they do not replay the first episodes.

A fresh run with ``imitation_teacher`` first warm-starts its policy (`sb3_ext.imitation`:
demonstrations, DAgger, a fit), saves it as the checkpoint of step 0 and records the warm
start in ``warm_start.json``; a resumed run never warm-starts again.

Runs written before these formats: a zip without ``mapf_run.json`` is resumed and loaded with
a warning (its config.json cannot be checked); a ``vecnormalize.pkl`` (SB3's pickle) is not
read, so such a run with ``normalize_values`` cannot be resumed (a clear error: train into a
new folder).

All input is checked before the first environment step: the config when it is built, the
encoder file and its map size, the run folder, the model's recorded config and its weights.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import importlib.util
import json
import math
import warnings
from pathlib import Path
from typing import Any

from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import (
    BaseCallback,
    CheckpointCallback,
    ProgressBarCallback,
)
from stable_baselines3.common.vec_env import VecEnv, VecMonitor, VecNormalize

from mapf_common.files import (
    check_writable_target,
    file_sha256,
    remove_temporaries,
    write_atomic,
)
from mapf_common.folder_lock import holds_folder_lock
from mapf_common.provenance import provenance
from sb3_ext.builder import build_ppo, load_run_encoder, run_map_to_latent
from sb3_ext.callbacks import MapfMetricsCallback
from sb3_ext.config import PPOConfig
from sb3_ext.diagnostics import DIAGNOSTICS_FILE, TrainingDiagnostics
from sb3_ext.imitation import warm_start
from sb3_ext.map_to_latent import MapToLatent
from sb3_ext.model_files import (
    check_training_config,
    load_training_state,
    load_vecnormalize,
    read_training_state,
    save_model_zip,
    write_vecnormalize,
)
from sb3_ext.runs import (
    CHECKPOINT_DIR,
    CHECKPOINT_PREFIX,
    CONFIG_FILE,
    LEGACY_VECNORMALIZE_SUFFIX,
    MODEL_FILE,
    RESUMABLE_FIELDS,
    RUN_FORMAT,
    RUN_VERSION,
    TB_LOG_NAME,
    VECNORMALIZE_FILE,
    WARM_START_FILE,
    checkpoint_path,
    latest_model,
    read_run,
    training_snapshot,
    vecnormalize_path,
    versions,
)
from sb3_ext.vec_env import MapfVecEnv, make_mapf_vec_env


def _resume_point(config: PPOConfig, out_dir: Path, resume: bool, encoder_sha: str | None
                  ) -> tuple[Path | None, list[dict], dict | None, dict | None]:
    """The resume point of the run folder.

    (model to continue from or None, earlier resumes, the stored "encoder" block of config.json or
    None, the stored provenance or None); ValueError if the folder clashes or its model was
    trained with another config.json than the one there now.
    """
    if not (out_dir / CONFIG_FILE).exists():
        return None, [], None, None
    run = read_run(out_dir)
    stored: PPOConfig = run["config"]
    if stored.algo != config.algo or stored.n_agents != config.n_agents:
        raise ValueError(f"{out_dir} holds a run of algo={stored.algo!r} with "
                         f"n_agents={_mix(stored)}; this config asks for "
                         f"algo={config.algo!r}, n_agents={_mix(config)}: choose another "
                         "out_dir")
    if not resume:
        raise ValueError(f"{out_dir} already holds a run ({CONFIG_FILE}); pass resume=True to "
                         "continue it or choose another out_dir")
    old, new = stored.to_dict(), config.to_dict()
    changed = sorted(k for k in old if old[k] != new[k] and k not in RESUMABLE_FIELDS)
    if changed:
        raise ValueError(f"{out_dir}: cannot resume with changed {changed} (stored "
                         f"{ {k: old[k] for k in changed} }, given { {k: new[k] for k in changed} }"
                         f"); only {list(RESUMABLE_FIELDS)} may change")
    stored_sha = run.get("encoder", {}).get("sha256") if run.get("encoder") else None
    if stored_sha != encoder_sha:
        raise ValueError(f"{out_dir}: the encoder file {config.encoder_path} differs from the "
                         "one this run was trained with (sha256 mismatch)")
    start = latest_model(out_dir)
    if start is not None:
        check_training_config(start, training_snapshot(run), out_dir / CONFIG_FILE)
    return start, list(run.get("resumes", [])), run.get("encoder"), run.get("provenance")


def _mix(config: PPOConfig) -> str:
    """`config`'s n_agents as written in messages: ``20`` or the mix ``[10, 20, 40]``."""
    return str(config.n_agents if isinstance(config.n_agents, int) else list(config.n_agents))


def _progress_bar_available(wanted: bool) -> bool:
    if wanted and (importlib.util.find_spec("tqdm") is None
                   or importlib.util.find_spec("rich") is None):
        warnings.warn("SB3's progress bar needs tqdm and rich (pip install tqdm rich); "
                      "training without it", stacklevel=3)
        return False
    return wanted


def build_env(config: PPOConfig, encoder: MapToLatent | None, seed: int,
              vecnormalize: Path | None = None) -> tuple[VecEnv, MapfVecEnv]:
    """(the env PPO gets, the `MapfVecEnv` inside it).

    ``make_mapf_vec_env`` (the config's ``n_agents``: one count or the scenes of a mixed crowd) →
    SB3's ``VecMonitor`` (per-agent ``rollout/ep_rew_mean``; per attempt with the env option
    ``contact_response="respawn"``, see `sb3_ext.vec_env`) →
    ``VecNormalize(norm_obs=False, norm_reward=True)`` if ``normalize_values`` (statistics
    loaded from `vecnormalize` when given).
    """
    base = make_mapf_vec_env(config.algo, config.n_agents, config.n_envs,
                             env_options=config.env_options, encoder=encoder, seed=seed,
                             num_cpus=config.num_cpus)
    env: VecEnv = VecMonitor(base)
    if config.normalize_values:
        if vecnormalize is not None:
            env = load_vecnormalize(vecnormalize, env)
        else:
            env = VecNormalize(env, norm_obs=False, norm_reward=True, gamma=config.gamma)
    return env, base


def _warm_start(model: PPO, env: VecEnv, venv: MapfVecEnv, config: PPOConfig,
                out_dir: Path, snapshot: dict[str, Any]) -> None:
    """The imitation warm start of a fresh run (`sb3_ext.imitation`), kept in the folder.

    The warm-started policy is saved as the checkpoint of step 0 (what imitation alone gives,
    for ``mapf-eval``; a run killed later resumes from it without a second warm start), and
    warm_start.json records what was done.
    """
    robots_per_step = sum(config.scene_agents)
    done = warm_start(model, env, venv.slices["local"],
                      config.navigation_for(config.agent_counts[0]),
                      teacher=config.imitation_teacher, rounds=config.imitation_rounds,
                      steps=math.ceil(config.imitation_steps / robots_per_step),
                      epochs=config.imitation_epochs, log_std=config.imitation_log_std,
                      seed=config.seed)
    checkpoint = checkpoint_path(out_dir, 0)
    save_model(model, checkpoint, snapshot)
    if config.normalize_values:
        save_vecnormalize(model, vecnormalize_path(checkpoint))
    write_atomic(out_dir / WARM_START_FILE,
                 (json.dumps(done.to_dict(), indent=2) + "\n").encode())


def steps_to_run(remaining: int, rollout: int) -> int:
    """Agent-steps ``learn(remaining)`` actually runs: whole rollouts of `rollout` steps.

    SB3 collects rollouts while ``num_timesteps`` is below the target, so it rounds
    `remaining` up to a multiple of `rollout` (``n_steps · num_envs``).
    """
    return math.ceil(max(remaining, 0) / rollout) * rollout


class RolloutProgressBar(ProgressBarCallback):
    """SB3's progress bar (tqdm + rich) whose total is the steps that will run.

    SB3's own bar takes ``learn``'s ``total_timesteps`` as its total, while the count goes on
    to the end of the last rollout: "4,096/1,000". This one's total is `steps_to_run`.
    """

    def _on_training_start(self) -> None:
        from tqdm import TqdmExperimentalWarning
        from tqdm.rich import tqdm

        remaining = self.locals["total_timesteps"] - self.model.num_timesteps
        total = steps_to_run(remaining, self.model.n_steps * self.training_env.num_envs)
        with warnings.catch_warnings():  # "rich is experimental", which SB3 silences too
            warnings.simplefilter("ignore", TqdmExperimentalWarning)
            self.pbar = tqdm(total=total)


class AtomicCheckpointCallback(CheckpointCallback):
    """SB3's CheckpointCallback, saving at multiples of `every` and writing each file atomically.

    It saves whenever ``num_timesteps`` crosses a multiple of `every` (so resumed runs keep the
    cadence), each zip with the run's `sb3_ext.runs.training_snapshot` (`training_config`)
    recorded.
    """

    def __init__(self, every: int, save_path: str | Path, save_vecnormalize: bool,
                 training_config: dict[str, Any] | None = None) -> None:
        super().__init__(every, str(save_path), CHECKPOINT_PREFIX,
                         save_vecnormalize=save_vecnormalize)
        self.every = every
        self.training_config = training_config
        self._last = 0

    def _on_training_start(self) -> None:
        self._last = self.num_timesteps

    def _on_step(self) -> bool:
        if self.num_timesteps // self.every > self._last // self.every:
            save_model(self.model, Path(self._checkpoint_path(extension="zip")),
                       self.training_config)
            if self.save_vecnormalize:
                save_vecnormalize(self.model, Path(self._checkpoint_path("vecnormalize_",
                                                                         extension="json")))
        self._last = self.num_timesteps
        return True


def save_model(model: PPO, path: Path, training_config: dict[str, Any] | None = None) -> Path:
    """``model.save`` into `path` atomically (SB3's zip format).

    It records `training_config` (`sb3_ext.runs.training_snapshot`) inside the zip when given
    (`sb3_ext.model_files.save_model_zip`).
    """
    return save_model_zip(model, path, training_config)


def save_vecnormalize(model: PPO, path: Path) -> Path | None:
    """The model's VecNormalize statistics, saved atomically as plain JSON.

    Written by `sb3_ext.model_files.write_vecnormalize`; None without value normalization.
    """
    normalizer = model.get_vec_normalize_env()
    if normalizer is None:
        return None
    return write_vecnormalize(normalizer, path)


def _write_config(out_dir: Path, config: PPOConfig, venv: MapfVecEnv,
                  map_to_h: MapToLatent | None, encoder_sha: str | None,
                  resumes: list[dict], source: dict | None) -> dict[str, Any]:
    """Write config.json; return its content.

    `source` is the provenance of the code that started the run (None: not recorded, a run started
    before provenance existed).
    """
    data = {
        "format": RUN_FORMAT, "version": RUN_VERSION, "config": config.to_dict(),
        "versions": versions(), "provenance": source,
        "layout": {"algo": config.algo, "observation_size": int(venv.observation_space.shape[0]),
                   "obs_dim": venv.obs_dim, "context_dim": venv.context_dim,
                   "slices": {k: [s.start, s.stop] for k, s in venv.slices.items()}},
        "encoder": None if map_to_h is None else {
            "path": config.encoder_path, "sha256": encoder_sha,
            "precision": map_to_h.precision,
            "h_normalization": None if map_to_h.normalization is None
            else map_to_h.normalization.to_dict()},
        "resumes": resumes,
    }
    if config.algo == "wm-local":  # only there, so other runs' records stay as they were
        data["layout"]["spatial_dim"] = venv.spatial_dim
        spatial = map_to_h.spatial_normalization
        data["encoder"]["spatial_normalization"] = None if spatial is None else spatial.to_dict()
    text = json.dumps(data, indent=2) + "\n"
    write_atomic(out_dir / CONFIG_FILE, text.encode("utf-8"))
    return data


@holds_folder_lock("out_dir")  # one writer per run folder, from before the resume point is read
def train(config: PPOConfig, out_dir: str | Path, *, progress_bar: bool = True,
          resume: bool = True, verbose: int = 0,
          callbacks: list[BaseCallback] | None = None) -> Path:
    """Train `config` into `out_dir` (see the module docstring); return the model path.

    Args:
        config: the run.
        out_dir: run folder, created if needed.
        progress_bar: SB3's progress bar (needs tqdm and rich; a warning and none otherwise),
            its total the steps that will run (`steps_to_run`: whole rollouts).
        resume: continue the run already in `out_dir`; False raises ValueError if there is one.
        verbose: SB3's verbosity (1 prints its log table each rollout).
        callbacks: more SB3 callbacks, run after ours.

    The model is ``out_dir/model.zip``; `sb3_ext.loading.load_actor` loads its actor without
    unpickling (SB3's ``PPO.load`` also reads it, unpickling its "data": trusted files only).
    If the run already reached ``total_steps``, nothing is trained and the latest model is
    saved as model.zip; a finished run asked for fewer steps keeps its own ``total_steps``.
    Temporary files a killed run left in `out_dir` are removed first.
    """
    if not isinstance(config, PPOConfig):
        raise ValueError(f"config must be a PPOConfig, got {type(config).__name__}")
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"out_dir {out_dir} exists and is not a folder")
    remove_temporaries(out_dir)  # a killed run's half-written model, checkpoint or config
    encoder = load_run_encoder(config)
    encoder_sha = None if encoder is None else file_sha256(config.encoder_path)
    start, resumes, stored_encoder, source = _resume_point(config, out_dir, resume,
                                                            encoder_sha)
    progress_bar = _progress_bar_available(progress_bar)

    state = None if start is None else read_training_state(start)  # ValueError: unreadable
    start_steps = 0 if state is None else state.num_timesteps
    if state is not None:
        stored_total = read_run(out_dir)["config"].total_steps
        if start_steps >= stored_total > config.total_steps:  # finished: nothing to train, and
            config = dataclasses.replace(config, total_steps=stored_total)  # its target stays
    vecnormalize = None
    if start is not None and config.normalize_values:
        vecnormalize = vecnormalize_path(start)
        if not vecnormalize.is_file():
            legacy = vecnormalize.with_suffix(LEGACY_VECNORMALIZE_SUFFIX)
            if legacy.is_file():
                raise ValueError(f"cannot resume {start}: its VecNormalize statistics are "
                                 f"{legacy}, a pickle written by an older version, which is "
                                 "not read (unpickling runs whatever code a file holds); "
                                 "train into a new out_dir")
            raise ValueError(f"cannot resume {start}: its VecNormalize statistics "
                             f"{vecnormalize} are missing")
    map_to_h = run_map_to_latent(config, encoder, stored_encoder)
    # TensorBoard writes its own files: its folder obeys the symlink rule (mapf_common.files)
    check_writable_target(out_dir / "tensorboard", kind="folder")
    env, venv = build_env(config, map_to_h, config.seed + start_steps, vecnormalize)
    try:
        # as a fresh run builds it; a resumed run then gets the zip's state (no PPO.load)
        model = build_ppo(config, env, venv, tensorboard_log=str(out_dir / "tensorboard"),
                          verbose=verbose)
        if start is None:
            source = provenance()
        else:
            load_training_state(model, state, start)
            model.set_random_seed(config.seed + start_steps)
            resumes = [*resumes, {"from": str(start.relative_to(out_dir)),
                                  "num_timesteps": start_steps, "provenance": provenance()}]
        snapshot = training_snapshot(_write_config(out_dir, config, venv, map_to_h,
                                                   encoder_sha, resumes, source))
        if start is None and config.imitation_teacher is not None:
            _warm_start(model, env, venv, config, out_dir, snapshot)
        remaining = config.total_steps - model.num_timesteps
        if remaining > 0:
            extra = [AtomicCheckpointCallback(config.checkpoint_every,
                                              out_dir / CHECKPOINT_DIR,
                                              config.normalize_values, snapshot)
                     ] if config.checkpoint_every else []
            diagnostics = TrainingDiagnostics(out_dir / DIAGNOSTICS_FILE)
            bar = [RolloutProgressBar()] if progress_bar else []  # SB3's, with the true total
            model.learn(remaining, callback=[MapfMetricsCallback(scene_sizes=venv.scene_sizes),
                                             diagnostics,
                                             *extra, *(callbacks or []), *bar],
                        tb_log_name=TB_LOG_NAME, reset_num_timesteps=start is None)
        model_path = save_model(model, out_dir / MODEL_FILE, snapshot)
        save_vecnormalize(model, out_dir / VECNORMALIZE_FILE)
    finally:
        env.close()
    return model_path


@holds_folder_lock("out_dir")
def restart_run(out_dir: str | Path) -> list[Path]:
    """Empty the run folder `out_dir` (its lock file aside), so that it trains from its start.

    For callers whose results must not depend on where a run was interrupted (the experiment
    pipeline): resuming PPO from a checkpoint is not bit-identical to training straight
    through, because the scenes' episodes in progress and their random streams are not in the
    checkpoint (a resumed run continues on new env seeds). Returns the entries removed. Only
    the folder's own entries are removed, a symlink as a link (never followed).
    """
    import shutil

    from mapf_common.folder_lock import LOCK_NAME

    removed = []
    for entry in sorted(Path(out_dir).iterdir()):
        if entry.name == LOCK_NAME:
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()
        removed.append(entry)
    return removed
