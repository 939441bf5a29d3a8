"""Env steps/s of hexjax's base env against bare ``jit(vmap(mjx.step))`` on the same model.

One "env step" is one control step: ``n_substeps`` physics steps (ctrl_dt / sim_dt), so both
columns count the same physics. Each measurement runs ``steps`` control steps inside one jitted
``lax.scan`` (dispatch amortised), after a warm-up call. The base rows' programs (a reset, and
bare MJX and the env per batch) are compiled first, all at once on a thread pool
(``--compile-workers``): on the GPU host (16 cores), compiled one after another, they did not
finish in 330 s; on the 2-core CPU compiling them at once gains little (115 s -> 107 s for 5
programs), and on the GPU host it is unmeasured.

    python bench/bench_env.py --robots g1 compact --batches 1 1024 4096 --json out.json
    python bench/bench_env.py --batches 1 8 --steps 20          # a quick CPU check
    python bench/bench_env.py --robots compact --skill walk --motions RUN/motions
    python bench/bench_env.py --matmul-precision default     # TF32 physics on an A100 / H100

``--skill`` adds two rows per robot and batch: the skill's training env (reference tracking,
rewards, command sampling) alone, and wrapped as brax PPO trains it (episode wrapper, auto-reset
and the domain-randomised model vmapped per env), so the cost of each layer shows.
"""

from __future__ import annotations

import json
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Literal

import jax
import jax.numpy as jnp
import tyro
from rich.console import Console
from rich.table import Table

from hexjax import embodiment
from hexjax.errors import HexjaxError
from hexjax.sim.env import EnvConfig, HumanoidEnv


@dataclass(frozen=True)
class Args:
    robots: tuple[str, ...] = ("g1", "compact")
    batches: tuple[int, ...] = (1, 1024, 4096)
    steps: int = 100  # control steps per timed call
    repeats: int = 3  # timed calls; the best is reported
    json: str | None = None  # write the rows here
    skill: str | None = None  # also time this WBC skill's training env (stand, walk, kneel)
    motions: str | None = None  # the skill's motion library (default: generate it with mink)
    sim_dt: float | None = None  # physics step override (EnvConfig.sim_dt); None: the model's
    # EnvConfig.matmul_precision of every env, bare MJX's too: "default" lets a GPU use TF32
    matmul_precision: Literal["highest", "default"] = "highest"
    compile_workers: int = 8  # programs compiled at once (each robot: a reset, 2 per batch)


def _time(fn, *args, repeats: int) -> float:
    jax.block_until_ready(fn(*args))  # warm-up (and the compile, for a function not yet compiled)
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - start)
    return best


@dataclass
class RobotPrograms:
    """One robot's programs: a batched reset at the largest batch (smaller batches take its first
    rows) and, per batch, ``steps`` control steps of bare MJX and of the env, as jitted functions
    with the shapes to lower them for."""

    name: str
    env: HumanoidEnv
    reset: object
    keys: jax.Array
    runs: dict  # (batch, "bare" | "env") -> (jitted function, argument shapes)


def robot_programs(
    name: str, batches, steps: int, sim_dt=None, precision="highest"
) -> RobotPrograms:
    emb = embodiment.load(name)
    env = HumanoidEnv(emb, EnvConfig(sim_dt=sim_dt, matmul_precision=precision))
    ctrl = jnp.asarray(emb.default_ctrl)

    def bare_step(d):  # the env's physics alone: its substeps of mjx.step, at its precision
        return env._physics(d, ctrl)

    @jax.jit
    def bare(d):
        return jax.lax.scan(lambda x, _: (jax.vmap(bare_step)(x), None), d, None, length=steps)[0]

    @jax.jit
    def with_env(s):
        act = jnp.zeros((s.obs.shape[0], env.action_size))
        return jax.lax.scan(lambda x, _: (jax.vmap(env.step)(x, act), None), s, None, length=steps)[
            0
        ]

    keys = jax.random.split(jax.random.PRNGKey(0), max(batches))
    reset = jax.jit(jax.vmap(env.reset))
    shapes = jax.eval_shape(reset, keys)
    runs = {}
    for b in batches:
        state = jax.tree.map(
            lambda a, b=b: jax.ShapeDtypeStruct((b, *a.shape[1:]), a.dtype), shapes
        )
        runs[(b, "bare")] = (bare, state.pipeline_state)
        runs[(b, "env")] = (with_env, state)
    return RobotPrograms(name, env, reset, keys, runs)


def compile_all(programs: list[RobotPrograms], workers: int) -> dict:
    """Compile every robot's reset and runs at once on a thread pool (XLA compiles outside the
    GIL): on a GPU each program takes 10-70 s to compile, and compiling them one after another
    took most of a 600 s call. Returns ``{(robot, key): compiled}`` with key "reset" or a run's."""
    jobs = {}
    for p in programs:
        jobs[(p.name, "reset")] = (p.reset, p.keys)
        jobs |= {(p.name, key): run for key, run in p.runs.items()}
    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        futures = {k: pool.submit(lambda f, x: f.lower(x).compile(), *v) for k, v in jobs.items()}
        return {k: f.result() for k, f in futures.items()}


def bench_robot(
    p: RobotPrograms, compiled: dict, batch: int, steps: int, repeats: int, states
) -> dict:
    first = jax.tree.map(lambda a: a[:batch], states)
    t_bare = _time(compiled[(p.name, (batch, "bare"))], first.pipeline_state, repeats=repeats)
    t_env = _time(compiled[(p.name, (batch, "env"))], first, repeats=repeats)
    return {
        "robot": p.name,
        "batch": batch,
        "bare_steps_per_s": batch * steps / t_bare,
        "env_steps_per_s": batch * steps / t_env,
        "ratio": t_bare / t_env,
        "sim_dt": float(p.env.sys.opt.timestep),
        "matmul_precision": p.env.config.matmul_precision,
        "device": jax.devices()[0].device_kind,
    }


def bench_skill(name: str, batch: int, args: Args) -> list[dict]:
    """The skill env alone, then under brax's training wrappers with domain randomisation."""
    import dataclasses

    from brax.envs.wrappers import training

    from hexjax.sim.randomize import domain_randomizer
    from hexjax.wbc.skills import registry

    emb = embodiment.load(name)
    cfg = dataclasses.replace(registry.default_config(args.skill), motions=args.motions)
    part = "kneel" if args.skill == "kneel" else "tracking"
    sub = getattr(cfg, part)
    env_cfg = dataclasses.replace(sub.env, matmul_precision=args.matmul_precision)
    if args.sim_dt is not None:
        env_cfg = dataclasses.replace(env_cfg, sim_dt=args.sim_dt)
    cfg = dataclasses.replace(cfg, **{part: dataclasses.replace(sub, env=env_cfg)})
    env = registry.make_env(emb, cfg, registry.load_motions(emb, cfg))
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    rows = []
    wrapped = training.wrap(env, randomization_fn=lambda sys: domain_randomizer(cfg.randomize)(
        sys, keys))  # fmt: skip
    for label, e, reset in (
        (f"{args.skill} env", env, jax.vmap(env.reset)),
        (f"{args.skill} env + DR wrappers", wrapped, wrapped.reset),
    ):
        act = jnp.zeros((batch, env.action_size))
        step = e.step if e is wrapped else jax.vmap(e.step)

        @jax.jit
        def run(s, step=step, act=act):
            return jax.lax.scan(lambda x, _: (step(x, act), None), s, None, length=args.steps)[0]

        t = _time(run, jax.jit(reset)(keys), repeats=args.repeats)
        rows.append({"robot": name, "batch": batch, "what": label,
                     "env_steps_per_s": batch * args.steps / t,
                     "matmul_precision": args.matmul_precision,
                     "device": jax.devices()[0].device_kind})  # fmt: skip
    return rows


def main(args: Args) -> list[dict]:
    programs = [
        robot_programs(r, args.batches, args.steps, args.sim_dt, args.matmul_precision)
        for r in args.robots
    ]
    start = time.perf_counter()
    compiled = compile_all(programs, args.compile_workers)
    print(f"compiled {len(compiled)} programs in {time.perf_counter() - start:.0f} s", flush=True)
    rows = []
    for p in programs:
        states = compiled[(p.name, "reset")](p.keys)
        for b in args.batches:  # each row is kept as it finishes: a time limit keeps the rest
            rows.append(bench_robot(p, compiled, b, args.steps, args.repeats, states))
            row = rows[-1]
            print(
                f"{p.name} batch {b}: bare {row['bare_steps_per_s']:,.0f}, env "
                f"{row['env_steps_per_s']:,.0f} steps/s ({row['ratio']:.2f} x bare)",
                flush=True,
            )
            _write(args.json, rows)
    table = Table(title=f"env steps/s (1 step = ctrl_dt of physics) on {rows[0]['device']}")
    for col in ("robot", "batch", "bare mjx", "hexjax env", "env / bare"):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(
            r["robot"],
            str(r["batch"]),
            f"{r['bare_steps_per_s']:,.0f}",
            f"{r['env_steps_per_s']:,.0f}",
            f"{r['ratio']:.2f}",
        )
    Console().print(table)  # printed before the skill rows, which compile much more
    _write(args.json, rows)
    if args.skill:
        for r in args.robots:
            for b in args.batches:
                for row in bench_skill(r, b, args):
                    rows.append(row)
                    print(f"{r} batch {b}: {row['what']}: {row['env_steps_per_s']:,.0f} steps/s")
                    _write(args.json, rows)
    return rows


def _write(path: str | None, rows: list[dict]) -> None:
    if path:
        with open(path, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    try:
        main(tyro.cli(Args))
    except HexjaxError as err:  # e.g. a robot whose model is not on this machine
        raise SystemExit(f"error: {err}") from None
