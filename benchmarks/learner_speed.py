"""SAC learners side by side: ms per plant step (env step + UTD gradient steps, batch 256).

For each network size and UTD, these learners run ``model.learn`` on the NARX reach env in
the same process, alternating, each repeat after a warm-up past ``learning_starts``:

* ``sb3``: SB3's ``SAC.train`` (``learner="sb3"``);
* ``fused``: the fused update (``learner="fused"``, :mod:`tdcr.sac.fused`);
* ``compiled``: the fused update with its network computations (:class:`StepFunctions`)
  through ``torch.compile`` (inductor's C++ backend, PyTorch's own random draws);
* ``graph``: a probe of what SBX does, in PyTorch: the fused step (entropy coefficient,
  critics, actor, their Adam steps, the Polyak update) as one pure function of tensors
  (:func:`graph_step`: gradients by ``torch.func.grad``, PyTorch's Adam written out),
  compiled whole; it keeps its own copies of the networks and optimiser moments
  (:class:`GraphLearner`) and writes the actor back after each update, so it is no learner
  for runs (no checkpoints, no warm-start features), only a measure of the speed;
* ``sbx`` (with ``--sbx``): SBX's SAC (JAX), whose ``train`` runs all UTD gradient steps in
  one jitted ``fori_loop``: a comparator only, it has none of the warm-start features.

The median of the repeats is reported with the ratio SB3 / learner, and each learner's
warm-up (``learning_starts`` + 2 plant steps: the first updates, i.e. the compilation or
jit). Beside them, the arithmetic
floor: the matmul FLOPs of one SAC update (:func:`update_flops`) over this CPU's measured
matmul throughput (batch 256 × the layer width), times the UTD. The CPU model, core count
and load average are recorded: the goal (UTD 10 with [256, 256] in ≤ 10 ms per plant step)
is judged against the floor on this CPU.

    python benchmarks/learner_speed.py [--json] [--updates 200] [--repeats 3] [--threads N] [--sbx]
        [--nets 64x64,256x256] [--utds 1,10,20] [--learners sb3,fused,compiled,graph]

On a shared machine use ``--threads 1``: two PyTorch threads on two busy cores wait for
each other in every small op (with ``--sbx`` it also keeps XLA on one thread).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import itertools
import os
import platform
import statistics
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from stable_baselines3.common.monitor import Monitor

from tdcr.clitools import emit
from tdcr.envs import LocalTask, NarxBackend, ReachEnv
from tdcr.sac.config import SacConfig, WarmStartConfig
from tdcr.sac.fused import EAGER, StepFunctions, fused_train, squashed_gaussian
from tdcr.sac.learner import build_model
from tdcr.sysid.synthetic import linear_narx

NETS = ((64, 64), (256, 256))
UTDS = (1, 10, 20)
BATCH = 256
LEARNERS = ("sb3", "fused", "compiled", "graph")
SBX_INSTALL = (
    "SBX is not installed: in the repository, python3.11 -m venv ../sbx-venv && echo"
    " $PWD/.venv/lib/python3.11/site-packages > ../sbx-venv/lib/python3.11/site-packages/shared.pth"
    " && ../sbx-venv/bin/pip install -c constraints.txt sbx-rl==0.28.0 jax==0.10.2 jaxlib==0.10.2,"
    " then run this script with ../sbx-venv/bin/python"
)
SINGLE_THREAD_XLA = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def make_env() -> gym.Env:
    return Monitor(ReachEnv(NarxBackend(linear_narx()), LocalTask(np.array([35.0, 0.0, -180.0]))))


def mlp_flops(sizes: list[int]) -> int:
    """Multiply-add FLOPs of one sample's forward pass through linear layers of ``sizes``."""
    return sum(2 * n_in * n_out for n_in, n_out in itertools.pairwise(sizes))


def update_flops(observations: int, actions: int, net: tuple[int, ...], batch: int) -> dict[str, int]:
    """Matmul FLOPs of one SAC update on ``batch`` samples (a backward pass costs two forward
    passes: input and weight gradients). Per sample, with A one actor and C one critic forward:
    actor on s (2A with its backward) and on s′ (A), the twin targets (2C), the twin critics
    with backward (6C), the actor loss through the twin critics (2C forward; backward 2C for the
    input gradients, and SB3 adds 2C of critic weight gradients it then drops)."""
    actor = mlp_flops([observations, *net, 2 * actions])  # mean and log-std heads
    critic = mlp_flops([observations + actions, *net, 1])
    fused = 4 * actor + 12 * critic
    return {"fused": batch * fused, "sb3": batch * (fused + 2 * critic)}


def matmul_gflops(width: int, batch: int = BATCH, repeats: int = 200) -> float:
    """Measured float32 throughput of (batch × width) @ (width × width), GFLOP/s (median of 5)."""
    a, b = torch.randn(batch, width), torch.randn(width, width)
    rates = []
    for _ in range(5):
        for _ in range(10):
            a @ b
        started = time.perf_counter()
        for _ in range(repeats):
            a @ b
        rates.append(2 * batch * width * width * repeats / (time.perf_counter() - started) / 1e9)
    return statistics.median(rates)


def cpu_description() -> dict:
    """CPU model (``lscpu``), cores and the 1-minute load average now."""
    try:
        lines = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout.splitlines()
        model = next((line.split(":", 1)[1].strip() for line in lines if line.startswith("Model name")), "")
    except OSError:
        model = ""
    return {
        "cpu": model or platform.processor(),
        "nproc": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "load_1min": os.getloadavg()[0],
    }


@functools.cache
def compiled_functions() -> StepFunctions:
    """The fused step's network computations through ``torch.compile`` (static shapes, each
    compiled with its backward on first call). ``fallback_random`` keeps PyTorch's own normal
    draws, so a compiled step draws the eager step's noise and equals it to float rounding."""
    return StepFunctions(
        *(
            torch.compile(f, dynamic=False, options={"fallback_random": True})
            for f in dataclasses.astuple(EAGER)
        )
    )


def linear_tensors(module: torch.nn.Module) -> list[torch.Tensor]:
    """Weight and bias of each of ``module``'s linear layers, in order."""
    return [t for m in module.modules() if isinstance(m, torch.nn.Linear) for t in (m.weight, m.bias)]


def relu_mlp(layers: list[torch.Tensor], x: torch.Tensor, last_relu: bool) -> torch.Tensor:
    """The ReLU network of ``layers`` (weight, bias, weight, …) at ``x``."""
    count = len(layers) // 2
    for i in range(count):
        x = F.linear(x, layers[2 * i], layers[2 * i + 1])
        x = torch.relu(x) if last_relu or i < count - 1 else x
    return x


def graph_sample(actor: list[torch.Tensor], observations, noise):
    """SB3's actor (hidden layers, then the mean and log-std heads: the last four tensors)
    as a function of its tensors: the squashed action for ``noise`` and its log-probability."""
    latent = relu_mlp(actor[:-4], observations, last_relu=True)
    mean = F.linear(latent, actor[-4], actor[-3])
    log_std = F.linear(latent, actor[-2], actor[-1]).clamp(-20, 2)  # SB3's LOG_STD_MIN/MAX
    return squashed_gaussian(mean, log_std, noise)


def graph_q_values(critic: list[torch.Tensor], observations, actions) -> tuple[torch.Tensor, torch.Tensor]:
    """SB3's two critics (their tensors one after the other) at (s, a)."""
    inputs, half = torch.cat([observations, actions], dim=1), len(critic) // 2
    return relu_mlp(critic[:half], inputs, False), relu_mlp(critic[half:], inputs, False)


def graph_min_q(critic: list[torch.Tensor], observations, actions):
    """The smaller of SB3's two critics at (s, a)."""
    return torch.minimum(*graph_q_values(critic, observations, actions))


def adam(params, grads, moments, squares, step, lr: float, betas=(0.9, 0.999), eps: float = 1e-8):
    """PyTorch's Adam step (no weight decay) as a function: new params, moments, squares."""
    moments = [torch.lerp(m, g, 1 - betas[0]) for m, g in zip(moments, grads, strict=True)]
    squares = [v * betas[1] + (1 - betas[1]) * g * g for v, g in zip(squares, grads, strict=True)]
    step_size, root = lr / (1 - betas[0] ** step), (1 - betas[1] ** step).sqrt()
    params = [
        p - step_size * m / (v.sqrt() / root + eps) for p, m, v in zip(params, moments, squares, strict=True)
    ]
    return params, moments, squares


def graph_step(state: dict, batch: tuple, noises: tuple, step, settings: tuple) -> dict:
    """:func:`tdcr.sac.fused.sac_step` with a learned α as a pure function: ``state`` holds
    the actor, critic and target tensors, log α and each one's Adam moments; ``batch`` is
    (s, a, s', r, done), ``noises`` the normal draws at s and s', ``step`` the Adam step
    count and ``settings`` (γ, τ, learning rate, target entropy)."""
    gamma, tau, lr, target_entropy = settings
    observations, actions, next_observations, rewards, dones = batch
    actor, critic, target, log_alpha = state["actor"], state["critic"], state["target"], state["log_alpha"]
    _, log_prob = graph_sample(actor, observations, noises[0])
    alpha = log_alpha.exp()
    alpha_grad = -(log_prob.detach() + target_entropy).mean().reshape(1)
    new = {}
    (new["log_alpha"],), (new["alpha_m"],), (new["alpha_v"],) = adam(
        [log_alpha], [alpha_grad], [state["alpha_m"]], [state["alpha_v"]], step, lr
    )
    next_actions, next_log_prob = graph_sample(actor, next_observations, noises[1])
    td = rewards + (1 - dones) * gamma * (
        graph_min_q(target, next_observations, next_actions) - alpha * next_log_prob
    )

    def critic_loss(tensors):
        return 0.5 * sum(F.mse_loss(q, td) for q in graph_q_values(tensors, observations, actions))

    new["critic"], new["critic_m"], new["critic_v"] = adam(
        critic, torch.func.grad(critic_loss)(critic), state["critic_m"], state["critic_v"], step, lr
    )
    frozen = [t.detach() for t in new["critic"]]

    def actor_loss(tensors):
        actions_pi, log_pi = graph_sample(tensors, observations, noises[0])
        return (alpha * log_pi - graph_min_q(frozen, observations, actions_pi)).mean()

    new["actor"], new["actor_m"], new["actor_v"] = adam(
        actor, torch.func.grad(actor_loss)(actor), state["actor_m"], state["actor_v"], step, lr
    )
    new["target"] = [torch.lerp(t, c, tau) for t, c in zip(target, frozen, strict=True)]
    return new


class GraphLearner:
    """:func:`graph_step` (compiled whole, or eager with ``compiled=False``) on copies of an
    SB3 SAC's tensors, fed from its replay buffer with PyTorch's normal draws in the fused
    step's order; ``train`` writes the actor back into the model after its updates."""

    def __init__(self, model, compiled: bool = True) -> None:
        self.model = model
        detached = lambda tensors: [t.detach().clone() for t in tensors]  # noqa: E731
        zeros = lambda tensors: [torch.zeros_like(t) for t in tensors]  # noqa: E731
        actor, critic = linear_tensors(model.actor), linear_tensors(model.critic)
        self.state = {
            "actor": detached(actor),
            "critic": detached(critic),
            "target": detached(linear_tensors(model.critic_target)),
            "log_alpha": model.log_ent_coef.detach().clone(),
            **{
                f"{name}_{moment}": zeros(t)
                for name, t in (("actor", actor), ("critic", critic))
                for moment in "mv"
            },
            "alpha_m": torch.zeros(1),
            "alpha_v": torch.zeros(1),
        }
        self.settings = (model.gamma, model.tau, model.lr_schedule(1.0), float(model.target_entropy))
        self.step = torch.compile(graph_step, dynamic=False, fullgraph=True) if compiled else graph_step
        self.steps = 0

    def train(self, gradient_steps: int, batch_size: int) -> None:
        for _ in range(gradient_steps):
            sample = self.model.replay_buffer.sample(batch_size)
            batch = (
                sample.observations,
                sample.actions,
                sample.next_observations,
                sample.rewards,
                sample.dones,
            )
            noises = tuple(
                torch.empty(batch_size, self.model.action_space.shape[0]).normal_() for _ in range(2)
            )
            self.steps += 1
            self.state = self.step(self.state, batch, noises, torch.tensor(float(self.steps)), self.settings)
        with torch.no_grad():
            torch._foreach_copy_(linear_tensors(self.model.actor), self.state["actor"])
        self.model._n_updates += gradient_steps


def sbx_sac() -> type:
    """SBX's SAC class; without SBX the script stops with :data:`SBX_INSTALL`."""
    try:
        from sbx import SAC
    except ImportError:
        sys.exit(SBX_INSTALL)
    return SAC


def sbx_model(net: tuple[int, ...], utd: int):
    """SBX's SAC with the settings of :func:`build`'s SB3 models (SBX's defaults are SB3's)."""
    config = SacConfig(net_arch=net, batch_size=BATCH, gradient_steps=utd, learning_starts=BATCH)
    return sbx_sac()(
        "MlpPolicy",
        make_env(),
        learning_rate=config.learning_rate,
        buffer_size=config.buffer_size,
        batch_size=BATCH,
        gamma=config.gamma,
        tau=config.tau,
        learning_starts=BATCH,
        gradient_steps=utd,
        policy_kwargs={"net_arch": list(net)},
        seed=config.seed,
    )


def build(learner: str, net: tuple[int, ...], utd: int):
    """A fresh agent of ``learner`` on the NARX reach env, batch 256, UTD ``utd``."""
    if learner == "sbx":
        return sbx_model(net, utd)
    config = SacConfig(
        net_arch=net,
        batch_size=BATCH,
        gradient_steps=utd,
        learning_starts=BATCH,
        learner="sb3" if learner == "sb3" else "fused",
    )
    model = build_model(make_env(), config, WarmStartConfig())
    if learner == "compiled":  # SB3's learn calls model.train(gradient_steps=…, batch_size=…)
        model.train = functools.partial(fused_train, model, functions=compiled_functions())
    if learner == "graph":
        model.train = GraphLearner(model).train
    return model


def ms_per_step(model, steps: int) -> float:
    started = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return 1000 * (time.perf_counter() - started) / steps


def measure(
    learners: tuple[str, ...], net: tuple[int, ...], utd: int, updates: int, repeats: int
) -> tuple[dict[str, float], dict[str, float]]:
    """Median ms per plant step of each learner, its runs interleaved so load hits all alike,
    and each learner's warm-up in seconds."""
    steps = max(5, updates // utd)
    models, warm_up = {}, {}
    for learner in learners:
        models[learner] = build(learner, net, utd)
        started = time.perf_counter()
        models[learner].learn(BATCH + 2)  # past learning_starts: every step now updates
        warm_up[learner] = time.perf_counter() - started
    times: dict[str, list[float]] = {learner: [] for learner in learners}
    for _ in range(repeats):
        for learner, model in models.items():
            times[learner].append(ms_per_step(model, steps))
    return {learner: statistics.median(values) for learner, values in times.items()}, warm_up


def integers(text: str, separator: str = ",") -> tuple[int, ...]:
    """``"1,10"`` → (1, 10)."""
    return tuple(int(part) for part in text.split(separator))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--updates", type=int, default=200, help="gradient steps per timed repeat")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads(), help="PyTorch threads")
    parser.add_argument("--sbx", action="store_true", help="also SBX's SAC (JAX; see SBX_INSTALL)")
    parser.add_argument(
        "--nets",
        type=lambda text: tuple(integers(net, "x") for net in text.split(",")),
        default=NETS,
        help="hidden layer widths per network, e.g. 64x64,256x256",
    )
    parser.add_argument(
        "--utds", type=integers, default=UTDS, help="gradient steps per plant step, e.g. 1,10"
    )
    parser.add_argument(
        "--learners",
        type=lambda text: tuple(text.split(",")),
        default=LEARNERS,
        help=f"of {','.join(LEARNERS)}; sb3 (the reference of the ratios) is required",
    )
    args = parser.parse_args()
    if "sb3" not in args.learners or not set(args.learners) <= set(LEARNERS):
        parser.error(f"--learners must include sb3 and name only {', '.join(LEARNERS)}. Got {args.learners}")
    torch.set_num_threads(args.threads)
    if args.sbx and args.threads == 1:  # read by XLA when SBX first imports JAX
        os.environ.setdefault("XLA_FLAGS", SINGLE_THREAD_XLA)
    if args.sbx:
        sbx_sac()  # before anything is measured
    learners = (*args.learners, "sbx") if args.sbx else args.learners
    env = make_env()
    observations, actions = env.observation_space.shape[0], env.action_space.shape[0]
    results: dict = {"before": cpu_description(), "batch": BATCH}
    for net in args.nets:
        name = "x".join(map(str, net))
        gflops = matmul_gflops(net[0])
        flops = update_flops(observations, actions, net, BATCH)
        results[f"{name}_matmul_gflops"] = gflops
        results[f"{name}_update_mflop"] = flops["fused"] / 1e6
        for utd in args.utds:
            timed, warm_up = measure(learners, net, utd, args.updates, args.repeats)
            key = f"{name}_utd{utd}"
            for learner in learners:
                results[f"{key}_{learner}_ms"] = timed[learner]
                results[f"{key}_{learner}_warm_up_s"] = warm_up[learner]
                if learner != "sb3":
                    results[f"{key}_sb3_over_{learner}"] = timed["sb3"] / timed[learner]
            results[f"{key}_floor_ms"] = 1000 * utd * flops["fused"] / (gflops * 1e9)
            line = ", ".join(f"{learner} {timed[learner]:.1f} ms" for learner in learners)
            print(f"{key}: {line}", file=sys.stderr)
    results["after"] = cpu_description()
    emit(results, args.json)


if __name__ == "__main__":
    main()
