"""``python -m hexjax.train_wbc --robot compact --skill walk --out runs/walk``: train one WBC skill.

stand and walk train with brax PPO (``hexjax.wbc.ppo``), kneel with AMP
(``hexjax.wbc.amp_train``). ``--help`` lists every field of the skill's :class:`TrainConfig`
(the defaults depend on ``--skill``; recipes in ``train/`` hold the released settings).

The run folder gets step-numbered orbax checkpoints (one at every ``num_evals`` point, evaluated
by brax or not: ``PPOConfig.run_evals``) and a JSON sidecar
(``hexjax.wbc.checkpoint``), ``metrics.json``, ``curves.png`` and, after a final evaluation,
``eval.json``. An existing folder is refused unless ``--overwrite`` (start again) or ``--resume``
(continue from its latest checkpoint; see :data:`RESUME_HELP` for what comes back).
``--init-from RUN`` starts a new stand or walk run from another trained run's policy, value and
normaliser (:func:`init_params` says which runs fit); the sidecar records where it came from.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from hexjax.errors import command
from hexjax.wbc.skills.registry import TrainConfig, default_config, get

RESUME_HELP = """--resume continues the run in --out from its latest checkpoint, up to
--ppo.num-timesteps. stand/walk (brax PPO): the policy, value and observation normaliser come
back through brax's restore_params. brax 0.14's ppo.train restores nothing else (its
restore_checkpoint_path and restore_params carry params only), so the Adam state restarts at
zero (its moments re-warm within a few updates) and brax's keys start again from --ppo.seed.
kneel (AMP): the policy, value, normaliser, discriminator, its feature statistics and both Adam
states come back and the iteration keys continue; the replay buffer starts empty and the envs
are reset."""


def parse(argv: list[str], default: TrainConfig | None = None) -> TrainConfig:
    """Defaults from ``--skill`` (or a recipe's ``default``); tyro parses every field."""
    import tyro

    if default is None:
        pre = argparse.ArgumentParser(add_help=False)
        pre.add_argument("--skill", default="walk")
        known, _ = pre.parse_known_args(argv)
        get(known.skill)
        default = default_config(known.skill)
    description = f"{(TrainConfig.__doc__ or '').strip()}\n\n{' '.join(RESUME_HELP.split())}"
    return tyro.cli(TrainConfig, default=default, args=argv, description=description)


# What the trainers report per episode, best first: brax's evaluator (``eval/*``, fresh episodes
# of the current policy), else its training episodes (``episode/*``, PPOConfig.run_evals off:
# the last 100 to end, exploring and randomised), else AMP's per-step rewards (``reward/*``).
REWARD_KEYS = ("eval/episode_reward", "episode/sum_reward", "reward/total")
LENGTH_KEYS = ("eval/avg_episode_length", "episode/length")
TERM_PREFIXES = ("eval/episode_reward/", "episode/reward/")
# Why episodes ended, by cause (``HumanoidEnv`` metrics ``end/<cause>``): a share of the episodes
# that ended (brax's training episodes; its evaluator's, which end on falls and limits alike).
END_PREFIXES = ("eval/episode_end/", "episode/end/")


def _source(key: str) -> str:
    """A curve's label: where its episodes come from, or the key itself."""
    if key.startswith("eval/"):
        return "evaluation episodes"
    return "training episodes" if key.startswith("episode/") else key


class _Progress:
    """A tqdm bar over env steps, with steps/s and ETA, fed from trainer callbacks."""

    def __init__(self, total: int, initial: int, enabled: bool):
        from tqdm import tqdm

        self.bar = tqdm(
            total=total, initial=initial, unit="step", unit_scale=True, disable=not enabled
        )
        self.start, self.t0, self.done = initial, time.time(), initial

    def update(self, step: int, metrics: dict) -> None:
        self.bar.update(max(step - self.done, 0))
        self.done = max(step, self.done)
        rate = (self.done - self.start) / max(time.time() - self.t0, 1e-9)
        postfix = {"steps/s": f"{rate:,.0f}"}
        for label, keys in (("reward", REWARD_KEYS), ("length", LENGTH_KEYS)):
            value = next((metrics[k] for k in keys if k in metrics), None)
            if value is not None:
                postfix[label] = f"{float(value):.3g}"
        self.bar.set_postfix(postfix)

    def rate(self) -> float:
        """This call's env steps/s so far (compiles included)."""
        return (self.done - self.start) / max(time.time() - self.t0, 1e-9)

    def close(self) -> float:
        self.bar.close()
        return self.rate()


class _RunClock:
    """The run's wall time (earlier calls included, compiles included) and, after every
    checkpoint, a sidecar that says how far the run got: a run stopped from outside (a time
    limit) still tells its step, wall time, metrics and env steps/s to ``--resume``,
    ``eval_wbc`` and the release."""

    def __init__(self, run: Path, sidecar: dict, wall_before: float):
        self.run, self.sidecar, self.t0, self.before = run, sidecar, time.time(), wall_before

    def seconds(self) -> float:
        return self.before + time.time() - self.t0

    def saved(self, step: int) -> None:
        """After a checkpoint (trainers save it before they report that point's metrics)."""
        self._write(step=step, wall_time_s=self.seconds())

    def recorded(self, record: dict, steps_per_s: float) -> None:
        """After a point's metrics: the newest ones, and this call's env steps/s so far."""
        self._write(metrics=record, env_steps_per_s=steps_per_s)

    def _write(self, **fields) -> None:
        from hexjax.wbc import checkpoint

        self.sidecar |= fields
        checkpoint.write_sidecar(self.run, self.sidecar)


def _scalars(metrics: dict) -> dict[str, float]:
    out = {}
    for k, v in metrics.items():
        try:
            out[k] = float(v)
        except (TypeError, ValueError):
            continue
    return out


def _train_ppo(env, cfg: TrainConfig, run: Path, start: int, restore, progress, history, clock):
    from hexjax.sim.randomize import domain_randomizer
    from hexjax.wbc import checkpoint
    from hexjax.wbc.ppo import train_ppo

    def on_progress(step: int, metrics) -> None:
        record = {"step": float(start + step), "wall_time_s": clock.seconds(), **_scalars(metrics)}
        history.append(record)
        progress.update(start + step, record)
        # Kept at every point, so a run stopped from outside still has its curve.
        (run / "metrics.json").write_text(json.dumps(history, indent=1))
        clock.recorded(record, progress.rate())

    def on_params(step: int, make_policy, params) -> None:
        if step > 0:
            checkpoint.save(run, start + step, params, keep=cfg.keep_checkpoints)
            clock.saved(start + step)
            progress.update(start + step, {})

    _, params, _ = train_ppo(
        env,
        dataclasses.replace(cfg.ppo, num_timesteps=cfg.ppo.num_timesteps - start),
        on_progress,
        policy_params_fn=on_params,
        randomization_fn=domain_randomizer(cfg.randomize) if cfg.domain_randomization else None,
        restore_params=restore,
    )
    return params


def _train_amp(env, cfg: TrainConfig, run: Path, restore, progress, history, clock):
    from hexjax.sim.randomize import domain_randomizer
    from hexjax.wbc import checkpoint
    from hexjax.wbc.amp_train import train_amp

    def on_progress(step: int, record) -> None:
        history.append({**_scalars(record), "step": float(step), "wall_time_s": clock.seconds()})
        progress.update(step, record)
        clock.recorded(history[-1], progress.rate())

    def on_checkpoint(step: int, params, learner) -> None:
        checkpoint.save(run, step, params, learner, keep=cfg.keep_checkpoints)
        clock.saved(step)
        (run / "metrics.json").write_text(json.dumps(history, indent=1))

    result = train_amp(
        env,
        env.expert_pairs(),
        dataclasses.replace(cfg.amp, ppo=cfg.ppo),
        on_progress,
        randomization_fn=domain_randomizer(cfg.randomize) if cfg.domain_randomization else None,
        restore=restore,
        checkpoint_fn=on_checkpoint,
    )
    return result.params


def _amp_restore(run: Path, start: int, params, started_from: dict | None = None):
    """What a kneel run continues from: ``None`` for a fresh run; with ``started_from`` (the
    sidecar's ``init_from`` record), a new run's policy, value and normaliser from another run
    (``--init-from``). Started from a stand, its discriminator and optimisers are new; started
    from another kneel run, it takes over that run's discriminator (the AMP features are the
    same) with its optimiser state where the source kept one (a release does not), and the PPO
    optimiser is new."""
    from hexjax.wbc import checkpoint
    from hexjax.wbc.amp_state import DISCRIMINATOR_ITEMS
    from hexjax.wbc.amp_train import AMPRestore

    if params is None:
        return None
    if started_from is not None:
        learner = None
        if get(started_from["skill"]).trainer == "amp":
            saved = checkpoint.restore_learner(Path(started_from["run"]), started_from["step"])
            if saved is not None:
                keep = (*DISCRIMINATOR_ITEMS, "disc_optimizer")
                learner = {k: saved[k] for k in keep if k in saved}
                print(f"{run}: the discriminator goes on from {started_from['run']}")
        return AMPRestore(step=0, params=params, learner=learner)
    learner = checkpoint.restore_learner(run, start)
    if learner is None:
        print(
            f"{run}: checkpoint {start} holds no AMP learner state; the discriminator and both "
            "optimisers start afresh"
        )
    return AMPRestore(step=start, params=params, learner=learner)


Series = list[tuple[str, list[tuple[float, float]]]]  # (label, [(env step, value)]) per curve


def curve_series(history: list[dict]) -> tuple[Series, Series, Series, Series]:
    """The curves of :func:`plot_curves` (reward, reward terms, episode length, what ended the
    episodes), each labelled with where its episodes come from (:data:`REWARD_KEYS`)."""

    def points(key: str) -> list[tuple[float, float]]:
        return [(h["step"], h[key]) for h in history if key in h]

    def by_name(prefixes: tuple[str, ...]) -> Series:
        return [
            (f"{k.removeprefix(prefix)} ({_source(k)})", points(k))
            for prefix in prefixes
            for k in sorted({k for h in history for k in h if k.startswith(prefix)})
        ]

    reward = [(_source(k), points(k)) for k in (*REWARD_KEYS, "reward/task", "reward/style")]
    length = [(_source(k), points(k)) for k in LENGTH_KEYS]
    panels = (reward, by_name(TERM_PREFIXES), length, by_name(END_PREFIXES))
    return tuple([(label, p) for label, p in panel if p] for panel in panels)


def plot_curves(history: list[dict], path: Path, title: str) -> None:
    """:func:`curve_series` against env steps, one panel each (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(20, 4))
    names = ("reward", "reward terms (per episode)", "episode length", "ended by (share)")
    for ax, name, panel in zip(axes, names, curve_series(history), strict=True):
        for label, points in panel:
            ax.plot(*zip(*points, strict=True), marker=".", label=label)
        ax.set_xlabel("env steps")
        ax.set_title(name)
        if ax.lines:
            ax.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _check_same_policy_io(previous: dict, cfg: TrainConfig, run: Path, verb="resume it") -> None:
    """Refuse to resume with other policy inputs or outputs than the run was trained with (the
    network would go on from parameters made for others; ``checkpoint.POLICY_SWITCHES``)."""
    from hexjax.errors import CheckpointError
    from hexjax.wbc import checkpoint

    section = "kneel" if cfg.skill == "kneel" else "tracking"
    trained_cfg = previous["config"].get(section, {})
    for name in checkpoint.POLICY_SWITCHES[section]:
        trained, wanted = trained_cfg.get(name), getattr(getattr(cfg, section), name)
        if trained is not None and trained != wanted:
            flag = f"--{section}.{'' if trained else 'no-'}{name.replace('_', '-')}"
            raise CheckpointError(
                f"{run} was trained with {name}={trained}; {verb} with {flag}, or train a new run"
            )


NETWORK_FIELDS = ("policy_hidden_layer_sizes", "value_hidden_layer_sizes", "activation")


def _source_blocks(previous: dict, source: Path) -> tuple[tuple[str, int], ...]:
    """The observation blocks of a run: from its sidecar, else (runs from before the sidecar
    kept them) from the env its config and motions build."""
    from hexjax.errors import CheckpointError

    if "observation_blocks" in previous:
        blocks = tuple((str(name), int(size)) for name, size in previous["observation_blocks"])
    else:
        from hexjax import embodiment
        from hexjax.wbc import checkpoint
        from hexjax.wbc.skills import registry

        cfg = checkpoint.from_jsonable(TrainConfig, previous["config"])
        emb = embodiment.load(previous["robot"])
        motions = registry.load_run_motions(source, emb, previous["skill"])
        blocks = registry.make_env(emb, cfg, motions).observation_blocks()
    if sum(size for _, size in blocks) != int(previous["observation_size"]):
        raise CheckpointError(
            f"--init-from {source}: its sidecar's observation_size {previous['observation_size']} "
            f"is not the {sum(size for _, size in blocks)} of its observation blocks, so it does "
            "not describe its policy; start from another run, or from scratch (--init-from None)"
        )
    return blocks


def init_params(
    cfg: TrainConfig,
    observation_blocks: tuple[tuple[str, int], ...],
    action_size: int,
    out: Path | None = None,
) -> tuple[tuple, dict]:
    """The ``(normalizer, policy, value)`` a new run starts from with ``cfg.init_from``, and
    what its sidecar records of them (folder, step, skill, commit, the source's observation
    blocks, which ``warm_start.adapt`` maps onto this run's ``observation_blocks``).

    The source must be a run (or release) of the same robot with the same actions and networks;
    its observation blocks must have the sizes this run's blocks of the same name have. Between
    stand and walk, the tracking switches must match too. A kneel run starts from a stand: the
    gait phase, base velocity and reference command are dropped; the reference gap and the
    actions, residuals around the stand's standing reference, become the kneel's, residuals
    around its clip (which starts standing).
    """
    from hexjax.errors import CheckpointError
    from hexjax.wbc import checkpoint, warm_start

    source = Path(str(cfg.init_from).format(robot=cfg.robot))
    if out is not None and source.resolve() == Path(out).resolve():
        raise CheckpointError(
            f"--init-from {source} is this run's own folder; continue it with --resume instead"
        )
    if not source.is_dir():
        raise CheckpointError(
            f"--init-from {source}: no such run folder; train that skill first, or start from "
            "scratch with --init-from None"
        )
    previous = checkpoint.read_sidecar(source)
    checkpoint.check_run(previous, source, cfg.robot, None)
    if int(previous["action_size"]) != action_size:
        raise CheckpointError(
            f"--init-from {source}: its policy has action_size {previous['action_size']}, this "
            f"run's {action_size}; pass a run of the same robot and actuators, or --init-from None"
        )
    blocks = _source_blocks(previous, source)
    try:
        warm_start.input_map(blocks, observation_blocks)
    except CheckpointError as err:
        raise CheckpointError(f"--init-from {source}: {err}") from None
    if get(previous["skill"]).trainer == "ppo" and get(cfg.skill).trainer == "ppo":
        _check_same_policy_io(previous, cfg, source, verb="start from it")
    networks = {"ppo": NETWORK_FIELDS}
    if get(previous["skill"]).trainer == "amp" and get(cfg.skill).trainer == "amp":
        networks["amp"] = ("disc_hidden_layer_sizes",)  # its discriminator goes on (_amp_restore)
    for section, names in networks.items():
        ours = getattr(cfg, section)
        theirs = checkpoint.from_jsonable(type(ours), previous["config"][section])
        for name in names:
            trained, wanted = getattr(theirs, name), getattr(ours, name)
            if trained != wanted:
                flag = f"--{section}.{name.replace('_', '-')}"
                raise CheckpointError(
                    f"--init-from {source}: its networks have {name}={trained}, this run's "
                    f"{wanted}; pass {flag} to match, or --init-from None"
                )
    step, params = checkpoint.restore(source, previous)
    record = {
        "run": str(source),
        "step": step,
        "skill": previous["skill"],
        "git_commit": previous.get("git_commit"),
        "observation_blocks": [list(b) for b in blocks],
    }
    return params, record


def train(cfg: TrainConfig) -> dict:
    """Train (or resume) one skill into ``cfg.out``; returns the final evaluation metrics (none
    with ``final_eval`` off)."""
    from hexjax import embodiment, runs
    from hexjax.eval_wbc import EvalArgs, evaluate, print_metrics
    from hexjax.wbc import checkpoint, warm_start
    from hexjax.wbc.skills import registry

    spec = get(cfg.skill)
    emb = embodiment.load(cfg.robot)
    start, restore, history, wall_before, init = 0, None, [], 0.0, None
    if cfg.resume:
        run = checkpoint.prepare_run(cfg.out, cfg.overwrite, cfg.resume)
        previous = checkpoint.read_sidecar(run)
        checkpoint.check_run(previous, run, cfg.robot, cfg.skill)
        _check_same_policy_io(previous, cfg, run)
        start, restore = checkpoint.restore(run, previous)
        wall_before = float(previous.get("wall_time_s", 0.0))
        if (run / "metrics.json").is_file():  # records past the checkpoint are trained again
            history = json.loads((run / "metrics.json").read_text())
            history = [h for h in history if h.get("step", 0.0) <= start]
        motions = registry.load_run_motions(run, emb, cfg.skill)
        env = registry.make_env(emb, cfg, motions)
        init = previous.get("init_from")  # the run started from it once; its checkpoints hold it
    else:
        out = runs.check_run_folder(cfg.out, cfg.overwrite, cfg.resume, checkpoint.SIDECAR)
        motions = registry.load_motions(emb, cfg)
        env = registry.make_env(emb, cfg, motions)
        if cfg.init_from is not None:  # checked before --overwrite deletes anything
            blocks = env.observation_blocks()
            restore, init = init_params(cfg, blocks, env.action_size, out)
            observations = warm_start.sample_observations(env, seed=cfg.ppo.seed)
            restore, init["adapted_inputs"] = warm_start.adapt(
                restore, observations, init["observation_blocks"], blocks
            )
            print(
                f"{out}: starting from {init['run']} (step {init['step']}, {init['skill']}; "
                f"inputs it lacked or never saw move, fitted to this skill: "
                f"{init['adapted_inputs']})"
            )
        run = checkpoint.prepare_run(cfg.out, cfg.overwrite, cfg.resume)
        registry.save_motions(run, motions)
    sidecar = {
        "format_version": checkpoint.FORMAT_VERSION,
        "robot": cfg.robot,
        "skill": cfg.skill,
        "config": checkpoint.to_jsonable(cfg),
        "git_commit": checkpoint.git_commit(),
        "device_kind": checkpoint.device_kind(),
        "observation_size": env.observation_size,
        "observation_blocks": [list(b) for b in env.observation_blocks()],
        "action_size": env.action_size,
        "step": start,
        "wall_time_s": wall_before,
        "metrics": history[-1] if history else {},
    }
    if init is not None:
        sidecar["init_from"] = init
    checkpoint.write_sidecar(run, sidecar)

    clock = _RunClock(run, sidecar, wall_before)
    progress = _Progress(cfg.ppo.num_timesteps, start, cfg.progress)
    if cfg.ppo.num_timesteps <= start:
        print(f"{run}: already trained to step {start}; evaluating only")
    elif spec.trainer == "ppo":  # both trainers checkpoint into `run` as they go
        _train_ppo(env, cfg, run, start, restore, progress, history, clock)
    else:
        amp_restore = _amp_restore(run, start, restore, None if cfg.resume else init)
        _train_amp(env, cfg, run, amp_restore, progress, history, clock)
    steps_per_s = progress.close()
    step = checkpoint.latest_step(run) or start
    wall = clock.seconds() - wall_before  # this call's part
    (run / "metrics.json").write_text(json.dumps(history, indent=1))
    plot_curves(history, run / "curves.png", f"{cfg.robot} {cfg.skill}")
    sidecar |= {
        "step": step,
        "wall_time_s": wall_before + wall,
        "metrics": history[-1] if history else {},
        "env_steps_per_s": steps_per_s,
    }
    checkpoint.write_sidecar(run, sidecar)
    print(
        f"trained {cfg.robot}/{cfg.skill} to step {step} in {wall:.0f} s "
        f"({steps_per_s:,.0f} env steps/s)"
    )

    if not cfg.final_eval:
        return {}
    metrics = evaluate(EvalArgs(ckpt=run, backend="mjx", eval=cfg.eval))
    print_metrics(metrics, f"{cfg.robot}/{cfg.skill} evaluation (MJX)")
    return metrics


@command
def main(argv: list[str] | None = None, default: TrainConfig | None = None) -> int:
    """The CLI; ``default`` is a recipe's config (``train/wbc_*.py``), else the skill's defaults."""
    train(parse(sys.argv[1:] if argv is None else argv, default))
    return 0


if __name__ == "__main__":
    sys.exit(main())
