"""``python -m hexjax.eval_wbc --ckpt runs/walk [--backend mujoco]``: evaluate a trained skill.

Episodes of ``eval.seconds`` (20 s) under the env's own random commands, upper-body targets and
pushes (``--eval.no-pushes``: none); only falls end an episode (tracking errors are measured, not
terminating). The kneel skill is commanded to kneel for the first half and to stand up for the
second. Finger and head targets are drawn as the run trained unless ``--eval.hand-fraction`` /
``--eval.head-fraction`` say otherwise: compare two runs trained with different shares under the
same ones.

Backends:

* ``mjx`` (default): the training env itself, vmapped over episodes and scanned in one jit.
* ``mujoco``: sim-to-sim. Physics is plain C MuJoCo (``mujoco.mj_step`` on ``MjData``); the
  observation, the command schedule, the action composition, latency and pushes are the env's own
  functions, applied with jax on the CPU to a ``Frame`` read from ``MjData``. Its fall rate is
  comparable with the MJX one.

Metrics (printed, and written to ``<ckpt>/eval[_mujoco].json``): fall rate, and the part of it
that fell within ``PUSH_WINDOW_S`` (3 s) after a push (with pushes every 5-10 s about a third of
the time lies in such a window; a share far above that means the kicks, not the skill's own
motion, bring it down); base velocity error (the mean velocity over each command segment, after
a 1 s settling time, against the command); reference tracking error (RMS joint error and mean
foot error to the reference); kneel success (reached the kneel height in the first half, back at
stand height at the end, never fell), drift (the base's distance from the clip's base path as
the hold ends) and turn (how far, in rad, its heading is then from the clip's; signed per clip,
the clip's heading minus the base's, in ``kneel_turn_signed_rad/<clip>``), and how far the
heading swings from there to the episode's end as the robot gets up (``kneel_rise_turn_rad``,
episodes still up at the end). The file also records what drew the episodes (seed, pushes, the
finger and head shares, rise starts), so that two evaluations say whether they are comparable.

``--eval.rise-starts`` (a stand): every episode starts from a frame of a kneel clip's rise, where
the ``WholeBodyController`` hands a kneel over to the stand: the stand's fall rate after a kneel,
and ``start_turn_rad``, the largest heading change in the first 2 s of the episodes still up then
(a stand should rise without turning; a walk turns on its yaw-rate commands).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from hexjax.errors import ConfigError, command
from hexjax.wbc.skills.registry import EvalConfig

SETTLE_S = 1.0
PUSH_WINDOW_S = 3.0  # a fall this soon after a push counts towards fall_rate_after_push
START_TURN_S = 2.0  # start_turn_rad: the heading's largest change over an episode's first 2 s


@dataclass(frozen=True)
class EvalArgs:
    """Evaluate a WBC checkpoint."""

    ckpt: Path  # a run folder written by python -m hexjax.train_wbc
    # mjx: the training env, vmapped and jitted; mujoco: sim-to-sim, physics in C MuJoCo
    backend: Literal["mjx", "mujoco"] = "mjx"
    robot: str | None = None  # refuse a checkpoint of another robot
    step: int | None = None  # the checkpoint to evaluate (default: the newest)
    eval: EvalConfig = EvalConfig()
    # metrics JSON (default: <ckpt>/eval.json or eval_mujoco.json; none for a release under
    # ckpts/, whose evaluations are the released ones)
    out: Path | None = None


def _eval_env(sidecar: dict, run: Path, eval_cfg: EvalConfig):
    from hexjax import embodiment
    from hexjax.wbc import checkpoint
    from hexjax.wbc.skills import registry
    from hexjax.wbc.skills.kneel import KneelEnv
    from hexjax.wbc.skills.tracking import with_eval_termination

    cfg = checkpoint.from_jsonable(registry.TrainConfig, sidecar["config"])
    never = (1e9, 1e9)
    cfg = dataclasses.replace(
        cfg,
        tracking=with_eval_termination(cfg.tracking),
        kneel=dataclasses.replace(
            cfg.kneel,
            clip_start_prob=0.0,
            command=dataclasses.replace(cfg.kneel.command, interval_s=never),
            max_position_error=None,  # measured (kneel_drift_m, kneel_turn_rad), not terminating
            max_heading_error=None,
        ),
    )
    fractions = {
        name: value
        for name in ("hand_fraction", "head_fraction")
        if (value := getattr(eval_cfg, name)) is not None
    }
    if fractions:
        cfg = _per_skill(
            cfg,
            lambda c: dataclasses.replace(c, command=dataclasses.replace(c.command, **fractions)),
        )
    if not eval_cfg.pushes:
        cfg = _per_skill(cfg, lambda c: dataclasses.replace(c, env=_no_pushes(c.env)))
    emb = embodiment.load(sidecar["robot"])
    motions = registry.load_run_motions(run, emb, sidecar["skill"])
    if eval_cfg.rise_starts:
        if sidecar["skill"] != "stand":
            raise ConfigError(
                f"--eval.rise-starts is for a stand (a kneel hands over to it); {run} is a "
                f"{sidecar['skill']}"
            )
        tracking = dataclasses.replace(cfg.tracking, stand_start_prob=0.0, rise_start_prob=1.0)
        cfg = dataclasses.replace(cfg, tracking=tracking)
        if not isinstance(motions, registry.StandMotions):  # trained without them
            from hexjax.wbc import motions as motion_lib

            generated = motion_lib.load_or_generate(emb, seed=cfg.motion_seed)
            motions = registry.StandMotions(
                motions, tuple(registry.pick_motions(generated, "kneel"))
            )
    env = registry.make_env(emb, cfg, motions)
    return env, cfg, isinstance(env, KneelEnv)


def _per_skill(cfg, change):
    """``cfg`` with ``change`` applied to its tracking (stand, walk) and kneel sections alike."""
    return dataclasses.replace(cfg, tracking=change(cfg.tracking), kneel=change(cfg.kneel))


def _no_pushes(env_cfg):
    return dataclasses.replace(env_cfg, push=dataclasses.replace(env_cfg.push, enabled=False))


def _script(env, kneel: bool, t, half, info):
    """The kneel skill's scripted command: kneel for the first half, then stand up."""
    if not kneel:
        return info
    import jax.numpy as jnp

    skill = info.skill
    command = env.posture_command(skill.command, jnp.asarray(t < half), skill.clip)
    return info.replace(skill=skill.replace(command=command))


def _measure(env, kneel: bool, data, info) -> dict:
    """Per-step quantities the metrics need, from mjx.Data or a Frame alike."""
    import jax.numpy as jnp

    from hexjax.sim.env import any_of

    finite = jnp.all(jnp.isfinite(data.qpos))
    out = {
        "done": any_of(env._episode_ends(data, info, finite)),
        "next_push": info.next_push,  # redrawn at each push: where it changes, a push happened
    }
    command = info.skill.command
    if kneel:
        err = env.posture_error(data, info.skill)
        out |= {
            "height_error": err["height"],
            "position_error": err["position"],
            "heading_error": err["heading"],
            "heading_offset": env.heading_offset(data, info.skill),  # signed: which way it turns
            "yaw": env.base_pose(data)[2],  # the base's heading (world), for the turn getting up
            "clip": info.skill.clip,
            "mode": command.mode,
        }
    else:
        err = env.tracking_errors(data, info.skill)
        out |= {
            "velocity": env.base_velocity(data),
            "command": command.velocity,
            "pose_error": err["pose"],
            "ee_error": err["ee"],
            "yaw": env.base_pose(data)[2],  # the base's heading (world), for the start's turn
        }
    return out


def _rollout_mjx(env, kneel: bool, apply, cfg: EvalConfig) -> dict:
    import jax

    steps = int(round(cfg.seconds / env.dt))
    half = steps // 2

    def episode(key):
        state = env.reset(key)

        def body(state, t):
            state = state.replace(
                info={**state.info, "env": _script(env, kneel, t, half, state.info["env"])}
            )
            state = env.step(state, apply(state.obs))
            return state, _measure(env, kneel, state.pipeline_state, state.info["env"])

        _, trace = jax.lax.scan(body, state, jax.numpy.arange(steps))
        return trace

    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), cfg.episodes)
    trace = jax.jit(jax.vmap(episode))(keys)  # (N, T, ...)
    return {k: np.asarray(v) for k, v in jax.device_get(trace).items()}


def _rollout_mujoco(env, kneel: bool, params, sidecar: dict, cfg: EvalConfig) -> dict:
    import jax
    import jax.numpy as jnp
    import mujoco
    from flax import struct

    from hexjax.sim.env import delay_action
    from hexjax.wbc import checkpoint

    @struct.dataclass
    class Frame:
        """The MjData fields the env's observation, reward-free measures and pushes read."""

        qpos: jax.Array
        qvel: jax.Array
        site_xpos: jax.Array
        site_xmat: jax.Array
        sensordata: jax.Array
        subtree_com: jax.Array

    cpu = jax.devices("cpu")[0]
    m = env.embodiment.mj_model
    steps = int(round(cfg.seconds / env.dt))
    half = steps // 2
    with jax.default_device(cpu):
        apply = checkpoint.make_apply(sidecar, jax.device_put(params, cpu))

        def control(frame, info, t):
            """What HumanoidEnv.step does around the physics, mirrored for C MuJoCo."""
            info = _script(env, kneel, t, half, info)
            measured = _measure(env, kneel, frame, info)
            action = apply(env._observation(frame, info))
            applied = env.compose_action(action, info.skill)
            key_skill, key_push, key_next = jax.random.split(info.rng, 3)
            skill = env.advance(info.skill, key_skill).replace(prev_action=info.last_action)
            queue, delayed = delay_action(info.action_queue, applied, info.latency)
            pushed = env._maybe_push(frame, info, key_push)
            info = env._advance_info(info, key_next, key_push, queue, delayed).replace(skill=skill)
            return env._ctrl(delayed), pushed.qvel, info, measured

        control = jax.jit(control)
        reset = jax.jit(env.reset)
        traces = []
        for i in range(min(cfg.episodes, cfg.max_cpu_episodes)):
            state = reset(jax.random.PRNGKey(cfg.seed * 1000 + i))
            data = mujoco.MjData(m)
            data.qpos[:] = np.asarray(state.pipeline_state.qpos)
            data.qvel[:] = np.asarray(state.pipeline_state.qvel)
            data.ctrl[:] = env.embodiment.default_ctrl
            mujoco.mj_forward(m, data)
            info, rows = state.info["env"], []
            for t in range(steps):
                frame = Frame(
                    *(
                        jnp.asarray(getattr(data, f), jnp.float32)
                        for f in (
                            "qpos",
                            "qvel",
                            "site_xpos",
                            "site_xmat",
                            "sensordata",
                            "subtree_com",
                        )
                    )
                )
                ctrl, qvel, info, measured = control(frame, info, t)
                data.ctrl[:] = np.asarray(ctrl)
                data.qvel[:] = np.asarray(qvel)
                mujoco.mj_step(m, data, nstep=env.embodiment.n_substeps)
                rows.append(jax.device_get(measured))
                if not np.all(np.isfinite(data.qpos)):
                    break
            traces.append({k: np.stack([r[k] for r in rows]) for k in rows[0]})
    length = max(len(tr["done"]) for tr in traces)
    padded = [{k: _pad(v, length) for k, v in tr.items()} for tr in traces]
    return {k: np.stack([tr[k] for tr in padded]) for k in padded[0]}


def _pad(x: np.ndarray, length: int) -> np.ndarray:
    if len(x) == length:
        return x
    fill = np.repeat(x[-1:], length - len(x), axis=0)
    if x.dtype == bool:
        fill[:] = True  # an episode cut short by non-finite physics counts as a fall
    return np.concatenate([x, fill])


def _fall_rate_after_push(trace: dict, fell: np.ndarray, dt: float) -> float:
    """Share of episodes whose fall came within ``PUSH_WINDOW_S`` after a push. A push shows as
    a change of the scheduled next push step (one step late in the MJX trace, which measures
    after the step: nothing next to a 3 s window)."""
    pushes = np.diff(trace["next_push"], axis=1) != 0  # (N, T - 1): pushed between t and t + 1
    window = int(round(PUSH_WINDOW_S / dt))
    first = np.argmax(fell, axis=1)
    after = [
        fell[n, -1] and bool(pushes[n, max(0, first[n] - window) : first[n]].any())
        for n in range(fell.shape[0])
    ]
    return float(np.mean(after))


def summarize(
    trace: dict, kneel: bool, dt: float, clip_names: tuple[str, ...] = ()
) -> dict[str, float | list[float]]:
    """Metrics from per-step traces of shape (N episodes, T steps, ...); ``clip_names`` (the
    kneel env's, by clip index) name the per-clip metrics."""
    fell = np.cumsum(trace["done"].astype(int), axis=1) > 0  # (N, T) latched
    alive = ~fell
    time_up = alive.sum(axis=1) * dt  # (N,)
    out = {
        "episodes": float(fell.shape[0]),
        "fall_rate": float(np.mean(fell[:, -1])),
        # time up before the fall (the whole episode without one): progress while all episodes fall
        "mean_time_up_s": float(np.mean(time_up)),
        # when the episodes that fell did (s, sorted): which part of an episode brings it down
        "fall_times_s": sorted(round(float(t), 3) for t in time_up[fell[:, -1]]),
    }
    if "next_push" in trace:
        out["fall_rate_after_push"] = _fall_rate_after_push(trace, fell, dt)
    if kneel:
        h, mode = trace["height_error"], trace["mode"]
        tol = 0.05
        half = h.shape[1] // 2
        reached = np.any((h[:, :half] < tol) & alive[:, :half], axis=1)
        returned = (h[:, -1] < tol) & alive[:, -1] & (mode[:, -1] != mode[:, 0])
        out |= {
            "kneel_reached": float(np.mean(reached)),
            "kneel_returned": float(np.mean(returned)),
            "kneel_success": float(np.mean(reached & returned)),
        }
        # how far the base has moved off the clip's by the end of the hold, where it rises (a
        # push moves a kneeling robot for good: --eval.no-pushes measures the controller's own)
        up = alive[:, half - 1]
        for name, key in (("kneel_drift_m", "position_error"), ("kneel_turn_rad", "heading_error")):
            value = trace[key][:, half - 1][up]
            out[name] = float(np.mean(value)) if value.size else float("nan")
        if "yaw" in trace:  # how far the heading swings from the hold's end to the episode's
            from hexjax.sim.tasks.geometry import wrap_angle

            last = alive[:, -1]
            swing = np.asarray(wrap_angle(trace["yaw"][:, -1] - trace["yaw"][:, half - 1]))
            out["kneel_rise_turn_rad"] = (
                float(np.mean(np.abs(swing[last]))) if last.any() else float("nan")
            )
        if "heading_offset" in trace:  # the turn's sign per clip (clip's heading - base's)
            clip, offset = trace["clip"][:, half - 1], trace["heading_offset"][:, half - 1]
            for i in range(int(clip.max()) + 1):
                name = clip_names[i] if i < len(clip_names) else str(i)
                value = offset[up & (clip == i)]
                out[f"kneel_turn_signed_rad/{name}"] = (
                    float(np.mean(value)) if value.size else float("nan")
                )
        return out
    settle = int(round(SETTLE_S / dt))
    errors = []  # (|mean vx - cmd vx|, |mean vxy - cmd vxy|, |mean yaw - cmd yaw|) per segment
    for n in range(fell.shape[0]):
        cmd, vel = trace["command"][n], trace["velocity"][n]
        change = np.flatnonzero(np.any(np.diff(cmd, axis=0) != 0, axis=1)) + 1
        for lo, hi in zip(np.r_[0, change], np.r_[change, len(cmd)], strict=True):
            window = np.arange(lo + settle, hi)
            window = window[alive[n, window]]
            if window.size < settle:
                continue
            delta = vel[window].mean(axis=0) - cmd[lo]
            errors.append((abs(delta[0]), float(np.linalg.norm(delta[:2])), abs(delta[2])))
    errors = np.asarray(errors).reshape(-1, 3)
    mean = errors.mean(axis=0) if len(errors) else np.full(3, np.nan)
    joints = max(int(trace.get("joints", 1)), 1)
    if "yaw" in trace:  # the largest heading change in the first START_TURN_S of each episode
        from hexjax.sim.tasks.geometry import wrap_angle

        first = min(int(round(START_TURN_S / dt)), trace["yaw"].shape[1])
        up = alive[:, first - 1]
        turn = np.abs(np.asarray(wrap_angle(trace["yaw"][:, :first] - trace["yaw"][:, :1])))
        out["start_turn_rad"] = float(np.mean(turn.max(axis=1)[up])) if up.any() else float("nan")
    out |= {
        "forward_velocity_error": float(mean[0]),
        "planar_velocity_error": float(mean[1]),
        "yaw_rate_error": float(mean[2]),
        "pose_rms_error": float(np.sqrt(np.mean(trace["pose_error"][alive]) / joints)),
        "foot_position_error": float(np.mean(trace["ee_error"][alive])),
    }
    return out


def evaluate(args: EvalArgs) -> dict[str, float | list[float]]:
    """Run the evaluation; returns (and writes to JSON) the metrics."""
    import jax

    from hexjax.wbc import checkpoint

    if args.out is not None:  # before the rollouts, not after: nothing measured is lost
        _writable(Path(args.out))
    policy = checkpoint.load_policy(args.ckpt, robot=args.robot, step=args.step)
    eval_cfg = args.eval
    if args.backend == "mjx":
        env, _, kneel = _eval_env(policy.sidecar, policy.run, eval_cfg)
        trace = _rollout_mjx(env, kneel, policy.apply, eval_cfg)
    else:  # the env's arrays must live on the CPU, next to MjData (the GPU may be the default)
        with jax.default_device(jax.devices("cpu")[0]):
            env, _, kneel = _eval_env(policy.sidecar, policy.run, eval_cfg)
        trace = _rollout_mujoco(env, kneel, policy.params, policy.sidecar, eval_cfg)
    if not eval_cfg.pushes:  # the push schedule still runs: no push to attribute a fall to
        trace.pop("next_push")
    if not kneel:
        trace["joints"] = len(env.tracked_joints)
    metrics = {
        "robot": policy.sidecar["robot"],
        "skill": policy.sidecar["skill"],
        "backend": args.backend,
        "step": policy.step,
        "seconds": eval_cfg.seconds,
        # what drew the episodes, so that two files say whether they are comparable
        "seed": eval_cfg.seed,
        "pushes": eval_cfg.pushes,
        "hand_fraction": eval_cfg.hand_fraction,  # None: as the run trained
        "head_fraction": eval_cfg.head_fraction,
        "rise_starts": eval_cfg.rise_starts,
        **summarize(trace, kneel, env.dt, getattr(env, "clip_names", ())),
    }
    out = args.out
    if out is None and not is_release(policy.run):
        out = policy.run / ("eval.json" if args.backend == "mjx" else "eval_mujoco.json")
    if out is not None:
        Path(out).write_text(json.dumps(metrics, indent=2))
    return metrics


def _writable(path: Path) -> None:
    """Make ``path``'s folder; a ``ConfigError`` naming ``--out`` if the file cannot go there."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"cannot make the folder of --out {path}: {err}") from err
    if path.is_dir():
        raise ConfigError(f"--out {path} is a folder; pass a file path, e.g. {path / 'eval.json'}")
    target = path if path.exists() else path.parent
    if not os.access(target, os.W_OK):
        raise ConfigError(f"--out {path} is not writable here; pass a file path you can write")


def is_release(run: Path) -> bool:
    """A folder written by ``hexjax.release`` (it holds a manifest)."""
    from hexjax.release import MANIFEST

    return (Path(run) / MANIFEST).is_file()


def print_metrics(metrics: dict, title: str) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title, caption=_nan_note(metrics))
    table.add_column("metric")
    table.add_column("value", justify="right")
    for k, v in metrics.items():
        if isinstance(v, list):
            v = ", ".join(f"{x:.1f}" for x in v) or "-"
        table.add_row(k, f"{v:.4g}" if isinstance(v, float) else str(v))
    Console().print(table)


def _nan_note(metrics: dict) -> str | None:
    """Why the velocity errors are NaN, when they are: no command segment was long enough."""
    if not np.isnan(metrics.get("forward_velocity_error", 0.0)):
        return None
    return (
        f"velocity errors are nan: no command was held {2 * SETTLE_S:g} s by a robot still up "
        f"({SETTLE_S:g} s to settle, then measured); evaluate longer episodes (--eval.seconds)"
    )


@command
def main(argv: list[str] | None = None) -> int:
    import tyro

    args = tyro.cli(EvalArgs, args=sys.argv[1:] if argv is None else argv)
    metrics = evaluate(args)
    print_metrics(metrics, f"{metrics['robot']}/{metrics['skill']} ({args.backend})")
    if args.out is None and is_release(args.ckpt):
        print(
            f"{args.ckpt} is a release: its evaluation files are left as released; "
            "--out FILE keeps these metrics"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
