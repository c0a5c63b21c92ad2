"""Single-agent DQN on gymnasium CartPole-v1 with the Reward-TD prioritized replay (paper §4.3).

Shows that ``uavswarm.replay`` drops into any TorchRL recipe: a plain TorchRL DQN (``GymEnv``,
``QValueActor``, ``EGreedyModule``, ``Collector`` — torchrl 0.14's name for
``SyncDataCollector`` — ``DQNLoss``, ``SoftUpdate``) whose replay buffer is a
``RewardTDReplayBuffer`` with ``RewardTDPrioritizedSampler`` (eq. 21–26) and, by default, the
``ForgettingWriter`` (lowest-priority eviction). The loss writes ``"td_error"`` into the sampled
batch and ``rb.update_tensordict_priority(batch)`` hands it to the sampler, exactly as with
TorchRL's own PER; the sampler's ``"priority_weight"`` reaches ``DQNLoss`` the same way.

The greedy policy is evaluated before and after training (mean return over a few episodes,
CartPole's maximum is 500); the default run (25k frames) takes about two minutes on one CPU
core; the training episodes go from ~20 (random) to well over 100.

Examples::

    python examples/reward_td_dqn.py                       # default run, prints start vs end return
    python examples/reward_td_dqn.py --frames 2000 --eval-episodes 2 --no-progress   # seconds
    python examples/reward_td_dqn.py --sampler per          # TorchRL PER (alpha=0.6) instead
    python examples/reward_td_dqn.py --rho 0 --psi inf --writer fifo   # TD-only ranks, no forgetting
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, PrioritizedSampler, RandomSampler, TensorDictRoundRobinWriter
from torchrl.envs import GymEnv, StepCounter, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP, EGreedyModule, QValueActor
from torchrl.objectives import DQNLoss, SoftUpdate
from tqdm import tqdm

from uavswarm.replay import ForgettingWriter, RewardTDPrioritizedSampler, RewardTDReplayBuffer


@dataclasses.dataclass
class Args:
    """The recipe's settings (defaults: a CartPole DQN that learns in about two minutes)."""

    frames: int = 25_000  # environment steps collected in total
    frames_per_batch: int = 200  # steps per collector batch
    init_random_frames: int = 1_000  # random-policy steps before learning starts
    updates_per_batch: int = 50  # gradient steps after each collector batch
    batch_size: int = 128  # minibatch size
    buffer_size: int = 20_000  # replay capacity
    lr: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.01  # SoftUpdate rate of the target network
    eps_start: float = 1.0  # e-greedy exploration, annealed linearly
    eps_end: float = 0.05
    eps_frames: int = 10_000
    hidden: int = 128
    sampler: str = "reward-td"  # reward-td | per | uniform
    writer: str = "forgetting"  # forgetting | fifo
    rho: float = 0.4  # Table 3
    eta: float = 1.0
    psi: float = 10.0
    eps: float = 1e-4
    beta: float | None = 0.4  # importance weights (None: off)
    seed: int = 0
    device: str = "cpu"
    eval_episodes: int = 5
    progress: bool = True


def build_parser() -> argparse.ArgumentParser:
    d = Args()
    p = argparse.ArgumentParser(
        prog="examples/reward_td_dqn.py",
        description=__doc__.split("\n\n")[0],
        epilog=__doc__.split("Examples::")[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--frames", type=int, default=d.frames, help=f"total environment steps (default {d.frames})")
    p.add_argument("--frames-per-batch", type=int, default=d.frames_per_batch,
                   help=f"steps per collector batch (default {d.frames_per_batch})")
    p.add_argument("--init-random-frames", type=int, default=d.init_random_frames,
                   help=f"random steps before learning (default {d.init_random_frames})")
    p.add_argument("--updates-per-batch", type=int, default=d.updates_per_batch,
                   help=f"gradient steps per collector batch (default {d.updates_per_batch})")
    p.add_argument("--batch-size", type=int, default=d.batch_size, help=f"minibatch size (default {d.batch_size})")
    p.add_argument("--buffer-size", type=int, default=d.buffer_size, help=f"replay capacity (default {d.buffer_size})")
    p.add_argument("--lr", type=float, default=d.lr, help=f"Adam learning rate (default {d.lr})")
    p.add_argument("--gamma", type=float, default=d.gamma, help=f"discount (default {d.gamma})")
    p.add_argument("--tau", type=float, default=d.tau, help=f"SoftUpdate rate of the target net (default {d.tau})")
    p.add_argument("--eps-start", type=float, default=d.eps_start, help=f"initial e-greedy epsilon (default {d.eps_start})")
    p.add_argument("--eps-end", type=float, default=d.eps_end, help=f"final e-greedy epsilon (default {d.eps_end})")
    p.add_argument("--eps-frames", type=int, default=d.eps_frames,
                   help=f"frames over which epsilon is annealed (default {d.eps_frames})")
    p.add_argument("--hidden", type=int, default=d.hidden, help=f"width of the two hidden layers (default {d.hidden})")
    p.add_argument("--sampler", choices=("reward-td", "per", "uniform"), default=d.sampler,
                   help="replay sampler: ours (eq. 21-26), TorchRL PER (alpha=0.6) or uniform (default reward-td)")
    p.add_argument("--writer", choices=("forgetting", "fifo"), default=d.writer,
                   help="eviction when full: lowest priority first (reward-td only) or FIFO (default forgetting)")
    p.add_argument("--rho", type=float, default=d.rho, help=f"reward-rank weight rho in [0, 1] (default {d.rho})")
    p.add_argument("--eta", type=float, default=d.eta, help=f"priority exponent eta >= 0 (default {d.eta})")
    p.add_argument("--psi", type=float, default=d.psi,
                   help=f"forgetting threshold psi on the sample count, 'inf' = off (default {d.psi:g})")
    p.add_argument("--eps", type=float, default=d.eps, help=f"epsilon added to both priorities (default {d.eps})")
    p.add_argument("--beta", type=float, default=d.beta,
                   help=f"importance-sampling exponent; negative = no weights (default {d.beta})")
    p.add_argument("--seed", type=int, default=d.seed, help=f"seed of torch, the env and the buffer (default {d.seed})")
    p.add_argument("--device", default=d.device, help=f"device of the networks and the buffer (default {d.device})")
    p.add_argument("--eval-episodes", type=int, default=d.eval_episodes,
                   help=f"greedy episodes averaged at start and end (default {d.eval_episodes})")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def parse_args(argv: list[str] | None = None) -> Args:
    ns = build_parser().parse_args(argv)
    values = {k: v for k, v in vars(ns).items() if k != "no_progress"}
    values["progress"] = not ns.no_progress
    if values["beta"] is not None and values["beta"] < 0:
        values["beta"] = None
    args = Args(**values)
    for name in ("frames", "frames_per_batch", "updates_per_batch", "batch_size", "buffer_size", "eps_frames", "hidden"):
        if getattr(args, name) < 1:
            raise SystemExit(f"error: --{name.replace('_', '-')}={getattr(args, name)} must be >= 1")
    if args.writer == "forgetting" and args.sampler != "reward-td":
        raise SystemExit(f"error: --writer forgetting needs --sampler reward-td (got --sampler {args.sampler})")
    return args


def make_env(seed: int, device: str) -> TransformedEnv:
    env = TransformedEnv(GymEnv("CartPole-v1", device=device), StepCounter())
    env.set_seed(seed)
    return env


def make_buffer(args: Args) -> RewardTDReplayBuffer:
    """The replay buffer: our sampler + writer, or a TorchRL baseline in the same class."""
    storage = LazyTensorStorage(args.buffer_size, device=args.device)
    if args.sampler == "reward-td":
        sampler = RewardTDPrioritizedSampler(
            args.buffer_size, rho=args.rho, eta=args.eta, eps=args.eps, psi=args.psi, beta=args.beta,
            reward_key=("next", "reward"), device=args.device,
        )
    elif args.sampler == "per":
        sampler = PrioritizedSampler(args.buffer_size, alpha=0.6, beta=0.4 if args.beta is None else args.beta)
    else:
        sampler = RandomSampler()
    writer = ForgettingWriter() if args.writer == "forgetting" else TensorDictRoundRobinWriter()
    return RewardTDReplayBuffer(
        storage=storage, sampler=sampler, writer=writer, batch_size=args.batch_size,
        generator=torch.Generator().manual_seed(args.seed),
    )


@torch.no_grad()
def evaluate(env, actor, episodes: int) -> float:
    """Mean return of the greedy policy over ``episodes`` episodes (CartPole caps at 500)."""
    returns = []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            rollout = env.rollout(500, actor, break_when_any_done=True)
            returns.append(float(rollout["next", "reward"].sum()))
    return sum(returns) / max(len(returns), 1)


def main(argv: list[str] | None = None) -> dict:
    """Train; return the start/end greedy returns, the episode returns seen and the buffer."""
    args = parse_args(argv)
    rb = make_buffer(args)  # validates the sampler settings before any work
    torch.manual_seed(args.seed)
    env = make_env(args.seed, args.device)
    eval_env = make_env(args.seed + 1, args.device)
    n_actions = env.action_spec.shape[-1]
    value_net = MLP(in_features=env.observation_spec["observation"].shape[-1], out_features=n_actions,
                    num_cells=[args.hidden, args.hidden], activation_class=torch.nn.ReLU, device=args.device)
    actor = QValueActor(value_net, in_keys=["observation"], spec=env.action_spec)
    exploration = EGreedyModule(env.action_spec, eps_init=args.eps_start, eps_end=args.eps_end,
                                annealing_num_steps=args.eps_frames)
    policy = TensorDictSequential(actor, exploration)

    loss_fn = DQNLoss(actor, action_space=env.action_spec, delay_value=True)
    loss_fn.make_value_estimator(gamma=args.gamma)
    target_updater = SoftUpdate(loss_fn, tau=args.tau)
    optimizer = torch.optim.Adam(loss_fn.parameters(), lr=args.lr)

    start_return = evaluate(eval_env, actor, args.eval_episodes)
    print(f"greedy return before training: {start_return:.1f} (mean of {args.eval_episodes} episodes)")

    collector = Collector(env, policy, frames_per_batch=args.frames_per_batch, total_frames=args.frames,
                          init_random_frames=args.init_random_frames, device=args.device,
                          auto_register_policy_transforms=False)
    episode_returns: list[float] = []
    updates, frames, t0 = 0, 0, time.perf_counter()
    bar = tqdm(total=args.frames, disable=not args.progress, desc="frames", unit="f")
    for data in collector:
        data = data.reshape(-1)
        frames += data.numel()
        done = data["next", "done"].squeeze(-1)
        episode_returns += data["next", "step_count"][done].squeeze(-1).float().tolist()  # return = length
        rb.extend(data)
        exploration.step(data.numel())
        if frames >= args.init_random_frames:
            for _ in range(args.updates_per_batch):
                batch = rb.sample()
                loss = loss_fn(batch)["loss"]
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                rb.update_tensordict_priority(batch)  # the TD errors DQNLoss wrote reach the sampler
                target_updater.step()
                updates += 1
        recent = episode_returns[-10:]
        bar.set_postfix(ret=f"{sum(recent) / max(len(recent), 1):.0f}", eps=f"{exploration.eps.item():.2f}")
        bar.update(data.numel())
    bar.close()
    collector.shutdown()

    end_return = evaluate(eval_env, actor, args.eval_episodes)
    print(f"greedy return after training:  {end_return:.1f} ({frames} frames, {updates} updates, "
          f"{time.perf_counter() - t0:.0f} s)")
    if episode_returns:
        k = min(10, len(episode_returns))
        first, last = episode_returns[:k], episode_returns[-k:]
        print(f"training episodes: first {k} mean {sum(first) / k:.1f}, last {k} mean {sum(last) / k:.1f}")
    return {"start_return": start_return, "end_return": end_return, "episode_returns": episode_returns,
            "updates": updates, "frames": frames, "buffer": rb, "args": args}


if __name__ == "__main__":
    import sys

    from uavswarm.config import run_main

    sys.exit(run_main(main))  # a bad setting: one line on stderr, exit status 2
