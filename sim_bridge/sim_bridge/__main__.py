"""`python -m sim_bridge {sim,expert,teleop,eval-expert,render} ... [--ros-args ...]`."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import numpy as np


def _split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """Our own options, and the `--ros-args ...` tail (handed to rclpy as it is)."""
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        return argv[:i], ["sim_bridge", *argv[i:]]
    return argv, ["sim_bridge"]


def _episodes_list(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected episode numbers like 0,19, got {text!r}") from None


def _int_list(text: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected integers like 1,0, got {text!r}") from None


def _float_list(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers like 0.5,-0.5, got {text!r}") from None


def make_expert(task: str, live: bool = False):
    """The task's expert: experts.make_expert, and the Pusher's (experts/pusher_plan.make:
    $BAGGER_PUSHER_EXPERT, else the planner offline and the scripted `jacobian` when `live`,
    the expert node answering within the arbiter's timeout)."""
    if task == "pusher":
        from .experts.pusher_plan import make as make_pusher

        return make_pusher(live=live)
    from .experts import make_expert as make

    return make(task)


def build_parser() -> argparse.ArgumentParser:
    from .tasks import TASKS

    p = argparse.ArgumentParser(
        prog="python -m sim_bridge",
        description="bagger's simulator side: MuJoCo tasks, experts and the rclpy bridge node. "
        "ROS options go after --ros-args (e.g. --ros-args -r __ns:=/robot1).",
    )
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="cmd", required=True)

    s = sub.add_parser("sim", help="run the task as a ROS 2 node (observation/command/episode)")
    s.add_argument("--task", choices=sorted(TASKS), default="reacher")
    s.add_argument("--episodes", type=int, default=20, help="episodes to run (default 20)")
    s.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep")
    s.add_argument("--seed", type=int, default=0, help="episode e is reset with seed + e (default 0)")
    s.add_argument("--first-episode", type=int, default=None,
                   help="number of the first episode (default: the arbiter's last_episode_processed + 1)")
    s.add_argument("--rate", type=float, default=None,
                   help="real time: control rate in Hz (default 1/dt of the task: Reacher 50, Hopper 125)")
    s.add_argument("--subscribers", type=int, default=3,
                   help="observation subscribers to wait for before the first step (default 3: "
                   "arbiter, novice, expert)")
    s.add_argument("--wait-topics", default="expert/command,novice/command",
                   help="comma-separated topics that must have a publisher and a subscriber before "
                   "the first step (default expert/command,novice/command; '' for none)")
    s.add_argument("--settle", type=float, default=1.0,
                   help="real time: seconds to wait after the peers are seen, before the first step "
                   "(default 1; DDS matches the expert -> arbiter link out of the sim's sight)")
    s.add_argument("--startup-timeout", type=float, default=60.0, help="seconds (default 60)")
    s.add_argument("--step-timeout", type=float, default=10.0,
                   help="lockstep: seconds to wait for one command (default 10)")
    s.add_argument("--episode-timeout", type=float, default=300.0,
                   help="lockstep: seconds to wait for the arbiter after an episode (default 300)")
    s.add_argument("--csv", type=Path, default=None, help="per-episode metrics CSV to write")
    s.add_argument("--video-dir", type=Path, default=None, help="write rendered episodes here (GIF + PNG)")
    s.add_argument("--video-episodes", type=_episodes_list, default=(),
                   help="comma-separated episode numbers to render (with --video-dir)")
    s.add_argument("--node-name", default="sim_bridge")
    s.add_argument("--io", choices=["bagger", "standard"], default="bagger",
                   help="bagger: bagger_msgs with (episode, step); standard: /joint_states (JointState) "
                   "out, Float64MultiArray efforts in on /forward_effort_controller/commands, episodes "
                   "by the arbiter's ~/start_episode and ~/end_episode services (default bagger)")
    s.add_argument("--arbiter", default="bagger_arbiter",
                   help="io standard: the arbiter's node name (its services, default bagger_arbiter)")

    e = sub.add_parser("expert", help="run the task's expert as a ROS 2 node (expert/command)")
    e.add_argument("--task", choices=sorted(TASKS), default="reacher")
    e.add_argument("--node-name", default="expert")
    e.add_argument("--mode", choices=["stream", "on-demand"], default="stream",
                   help="stream: answer every observation; on-demand: answer each request on "
                   "expert/request once (the arbiter's expert_mode:=on_demand)")
    e.add_argument("--cost-ms", type=float, default=0.0,
                   help="make each action cost this much CPU time (a stand-in for a planner: "
                   "the expert probes its own sensitivity; the action is unchanged)")

    e.add_argument("--io", choices=["bagger", "standard"], default="bagger",
                   help="standard: /joint_states in, Float64MultiArray out on expert/commands (default bagger)")

    t = sub.add_parser("teleop", help="a person as the expert: sensor_msgs/Joy on joy -> expert/command "
                       "(teleop_twist_joy's conventions; each flag is also a ROS parameter of the same "
                       "name with _ for -)")
    t.add_argument("--task", choices=sorted(TASKS), default="reacher",
                   help="gives act_dim (default reacher: 2)")
    t.add_argument("--act-dim", type=int, default=None, help="action dimensions (default: the task's)")
    t.add_argument("--node-name", default="teleop")
    t.add_argument("--mode", choices=["stream", "on-demand"], default="stream",
                   help="stream: a command per observation; on-demand: one per expert/request "
                   "(the arbiter's expert_mode:=on_demand)")
    t.add_argument("--axis-action", type=_int_list, default=[],
                   help="Joy axis per action dimension, comma-separated, -1 for none "
                   "(default 1,0,4,3,2,5 cut to act_dim: left stick, right stick, triggers)")
    t.add_argument("--scale-action", type=_float_list, default=[0.5],
                   help="scale per dimension, or one for all (default 0.5); negative inverts")
    t.add_argument("--scale-action-turbo", type=_float_list, default=[1.0],
                   help="the scales while the turbo button is held (default 1.0)")
    t.add_argument("--enable-button", type=int, default=0,
                   help="the deadman button: no command unless held (default 0)")
    t.add_argument("--enable-turbo-button", type=int, default=-1, help="turbo button (default -1: none)")
    t.add_argument("--no-require-enable-button", dest="require_enable_button", action="store_false",
                   help="send commands without the deadman (require_enable_button:=false)")
    t.add_argument("--joy-timeout-s", type=float, default=0.5,
                   help="a Joy message older than this counts as released (default 0.5; 0: never)")

    v = sub.add_parser("eval-expert", help="score the expert offline (no ROS) over seeds")
    v.add_argument("--task", choices=sorted(TASKS), default="reacher")
    v.add_argument("--seeds", type=int, default=100,
                   help="episodes, seeds first-seed .. first-seed+N-1 (default 100)")
    v.add_argument("--first-seed", type=int, default=0)

    r = sub.add_parser("render", help="render one expert episode offscreen (MUJOCO_GL=egl)")
    r.add_argument("--task", choices=sorted(TASKS), default="reacher")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--out", type=Path, default=Path("runs/render/episode"),
                   help="output stem: writes STEM.gif and STEM_last.png")
    return p


def main(argv: list[str] | None = None) -> int:
    own, ros_args = _split_ros_args(list(sys.argv[1:] if argv is None else argv))
    args = build_parser().parse_args(own)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
        datefmt="%H:%M:%S",
    )
    if args.cmd == "sim":
        return _sim(args, ros_args)
    if args.cmd == "expert":
        return _expert(args, ros_args)
    if args.cmd == "teleop":
        return _teleop(args, ros_args)
    if args.cmd == "eval-expert":
        return _eval_expert(args)
    if args.cmd == "render":
        return _render(args)
    return 2


def _sim(args: argparse.Namespace, ros_args: list[str]) -> int:
    from .bridge import BridgeConfig, BridgeError, SimBridge, summary
    from .ros_common import Stop, ros_node
    from .tasks import make_task

    wait_topics = args.wait_topics
    if args.io == "standard" and wait_topics == "expert/command,novice/command":
        wait_topics = "expert/commands,novice/commands"
    cfg = BridgeConfig(
        episodes=args.episodes, mode=args.mode, seed=args.seed, first_episode=args.first_episode,
        rate_hz=args.rate, subscribers=args.subscribers,
        settle_s=args.settle,
        wait_topics=tuple(t for t in wait_topics.split(",") if t.strip()), startup_timeout_s=args.startup_timeout,
        step_timeout_s=args.step_timeout, episode_timeout_s=args.episode_timeout, csv_path=args.csv,
        video_dir=args.video_dir, video_episodes=args.video_episodes,
    )
    task = make_task(args.task)
    try:
        with ros_node(args.node_name, ros_args) as (node, _):
            bridge: SimBridge
            if args.io == "standard":
                from .standard_io import StandardSimBridge

                bridge = StandardSimBridge(node, task, cfg, arbiter=args.arbiter)
            else:
                bridge = SimBridge(node, task, cfg)
            try:
                results = bridge.run()
            finally:
                print(f"[sim] summary: {summary(bridge.results)}", flush=True)
    except BridgeError as err:
        print(f"[sim] ERROR: {err}", file=sys.stderr, flush=True)
        return 1
    except Stop as sig:
        print(f"[sim] stopped by {sig}", file=sys.stderr, flush=True)
        return 130
    return 0 if len(results) == cfg.episodes else 1


def _expert(args: argparse.Namespace, ros_args: list[str]) -> int:
    from .expert_node import ExpertNode
    from .ros_common import Stop, ros_node
    from .tasks import make_task

    if args.io == "standard" and (args.mode != "stream" or args.cost_ms):
        print("sim_bridge expert: --io standard streams (no --mode on-demand, no --cost-ms)", file=sys.stderr)
        return 2
    task = make_task(args.task)
    expert = make_expert(args.task, live=True)
    try:
        with ros_node(args.node_name, ros_args) as (node, _):
            if args.io == "standard":
                from .standard_io import StandardExpertNode

                en: ExpertNode | StandardExpertNode = StandardExpertNode(node, expert, task)
            else:
                en = ExpertNode(node, expert, task.obs_dim, mode=args.mode, cost_ms=args.cost_ms)
            logging.getLogger("sim_bridge.expert").info(
                "expert %s up (io %s, %s, cost %.1f ms)", expert.name, args.io, args.mode, args.cost_ms
            )
            while True:
                time.sleep(0.5)
    except Stop:
        print(f"[expert] {en.summary()}", flush=True)
        return 0


def _teleop(args: argparse.Namespace, ros_args: list[str]) -> int:
    from .ros_common import Stop, ros_node
    from .tasks import make_task
    from .teleop import MappingError, TeleopNode, TeleopParams

    act_dim = args.act_dim if args.act_dim is not None else make_task(args.task).act_dim
    params = TeleopParams(
        act_dim=act_dim, mode=args.mode, axis_action=args.axis_action, scale_action=args.scale_action,
        scale_action_turbo=args.scale_action_turbo, enable_button=args.enable_button,
        enable_turbo_button=args.enable_turbo_button, require_enable_button=args.require_enable_button,
        joy_timeout_s=args.joy_timeout_s,
    )
    tn = None
    try:
        with ros_node(args.node_name, ros_args) as (node, _):
            tn = TeleopNode(node, params)
            logging.getLogger("sim_bridge.teleop").info(
                "teleop up (%s, enable button %d%s): %s", tn.mode, tn.params.enable_button,
                "" if tn.params.require_enable_button else " not required", tn.teleop.mapping.table())
            while True:
                time.sleep(0.5)
    except MappingError as err:
        print(f"[teleop] ERROR: {err}", file=sys.stderr, flush=True)
        return 2
    except Stop:
        if tn is not None:
            print(f"[teleop] {tn.summary()}", flush=True)
        return 0


def rollout_expert(task_name: str, seed: int) -> tuple[float, int, float]:
    """One episode of the expert alone: (return, length, final distance or nan)."""
    from .tasks import make_task

    task = make_task(task_name)
    expert = make_expert(task_name)
    obs = task.reset(seed)
    expert.reset()
    ret, n = 0.0, 0
    for _ in range(task.max_steps):
        res = task.step(expert.act(obs))
        obs, ret, n = res.observation, ret + res.reward, n + 1
        if res.terminated:
            break
    dist = float(task.distance()) if hasattr(task, "distance") else float("nan")
    return ret, n, dist


def _eval_expert(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    rets, lens, dists = [], [], []
    for s in range(args.first_seed, args.first_seed + args.seeds):
        r, n, d = rollout_expert(args.task, s)
        rets.append(r)
        lens.append(n)
        dists.append(d)
    wall = time.perf_counter() - t0
    rets_a = np.array(rets)
    print(f"task {args.task}, {args.seeds} seeds from {args.first_seed}: return "
          f"{rets_a.mean():.3f} +- {rets_a.std():.3f} (min {rets_a.min():.3f}, max {rets_a.max():.3f}), "
          f"mean length {np.mean(lens):.1f}, {1e3 * wall / sum(lens):.3f} ms per step")
    if not np.all(np.isnan(dists)):
        print(f"final distance: max {np.nanmax(dists) * 100:.2f} cm, mean {np.nanmean(dists) * 100:.2f} cm")
    radius = SUCCESS_RADIUS.get(args.task)
    if radius is not None:
        # The last line, in this form (scripts read it): success S of N.
        print(f"mean return {rets_a.mean():.3f}")
        print(f"success {int(np.sum(np.array(dists) < radius))} of {args.seeds}")
    return 0


# Tasks with a success criterion: the final distance (object to goal) under this (m).
SUCCESS_RADIUS = {"pusher": 0.05}


def _render(args: argparse.Namespace) -> int:
    from .render import OffscreenRenderer, save_frames
    from .tasks import make_task

    task = make_task(args.task)
    expert = make_expert(args.task)
    renderer = OffscreenRenderer(task)
    obs = task.reset(args.seed)
    frames = [renderer.frame()]
    for _ in range(task.max_steps):
        res = task.step(expert.act(obs))
        obs = res.observation
        frames.append(renderer.frame())
        if res.terminated:
            break
    path = save_frames(frames, args.out, fps=1.0 / task.dt)
    print(f"wrote {path} ({len(frames)} frames)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
