"""The fleet's report: per-robot and fleet lines from a `launch_scripts/fleet.sh` run directory.

Reads DIR/robot_<i>/metrics.csv (one row per episode, sim_bridge.metrics) and the idle steps from
DIR/robot_<i>/arbiter.log (the arbiter's per-episode line, `idle N`), prints

    robot robot_<i>: return_mean= queries= expert_steps= idle_steps= safety_events= ...
    fleet: robots= experts= episodes= rohe= queries= idle_steps= safety_events= return_mean= ...

and writes DIR/fleet.csv (one row per robot, then one row `fleet`).

ROHE (return on human effort, Fleet-DAgger): here successes per 100 expert actions, where a
success is an episode whose final task distance (Reacher: fingertip to target) is under
SUCCESS_DISTANCE, and an expert action is a command the expert computed for the robot (the
CSV's expert_calls: on demand, one per granted request).

Run: python -m sim_bridge.fleet_report DIR --robots N --experts K --episodes E [--independent]
"""

from __future__ import annotations

import argparse
import csv
import math
import re
import sys
from dataclasses import asdict, dataclass, fields
from pathlib import Path

SUCCESS_DISTANCE = 0.02  # m
# The arbiter's per-episode line: `episode    3  return ...  idle 12 ...` (idle from the allocator's deferrals).
_EPISODE_LINE = re.compile(r"\bepisode\s+(\d+)\s+return\b")
_IDLE = re.compile(r"\bidle\s+(\d+)")
# The expert's last line (sim_bridge expert, on stop): `[expert] expert on-demand: answered N, ... compute_s X`.
_EXPERT = re.compile(r"answered (\d+),.*compute_s ([0-9.]+)")


@dataclass
class RobotSummary:
    robot: str
    episodes: int = 0
    steps: int = 0
    return_mean: float = float("nan")
    successes: int = 0
    queries: int = 0
    expert_steps: int = 0
    expert_actions: int = 0
    idle_steps: int = 0
    safety_events: int = 0
    unsafe_episodes: int = 0
    fallbacks: int = 0
    model_version_last: int = 0
    final_distance_mean: float = float("nan")


def rohe(successes: int, expert_actions: int) -> float:
    """Successes per 100 expert actions (NaN when the expert never acted)."""
    return 100.0 * successes / expert_actions if expert_actions > 0 else float("nan")


def idle_per_episode(log: Path) -> dict[int, int]:
    """The `idle N` of each per-episode line of an arbiter log (empty when it has none)."""
    out: dict[int, int] = {}
    if not log.is_file():
        return out
    for line in log.read_text(errors="replace").splitlines():
        m = _EPISODE_LINE.search(line)
        if not m:
            continue
        idle = _IDLE.search(line[m.end():])
        if idle:
            out[int(m.group(1))] = int(idle.group(1))
    return out


def expert_answers(host_dir: Path) -> dict[str, tuple[int, float]]:
    """Each expert's answered requests and its compute seconds, from DIR/host/expert_*.log."""
    out: dict[str, tuple[int, float]] = {}
    for log in sorted(host_dir.glob("expert_*.log")):
        found = _EXPERT.findall(log.read_text(errors="replace"))
        if found:
            n, secs = found[-1]
            out[log.stem] = (int(n), float(secs))
    return out


def summarize_robot(robot_dir: Path) -> RobotSummary:
    s = RobotSummary(robot=robot_dir.name)
    path = robot_dir / "metrics.csv"
    rows = list(csv.DictReader(path.open())) if path.is_file() else []
    idle = idle_per_episode(robot_dir / "arbiter.log")
    s.episodes = len(rows)
    if not rows:
        return s
    s.steps = sum(int(r["length"]) for r in rows)
    s.return_mean = sum(float(r["episode_return"]) for r in rows) / len(rows)
    dist = [float(r.get("final_distance") or "nan") for r in rows]
    s.successes = sum(1 for d in dist if d < SUCCESS_DISTANCE)
    known = [d for d in dist if not math.isnan(d)]
    s.final_distance_mean = sum(known) / len(known) if known else float("nan")
    s.queries = sum(int(r["queries"]) for r in rows)
    s.expert_steps = sum(int(r["expert_steps"]) for r in rows)
    s.expert_actions = sum(int(r.get("expert_calls") or 0) for r in rows)
    s.fallbacks = sum(int(r["fallbacks"]) for r in rows)
    s.idle_steps = sum(idle.get(int(r["episode"]), 0) for r in rows)
    s.safety_events = sum(
        int(r.get("joint_limit_hits") or 0) + int(r.get("arm_contacts") or 0) + int(r.get("object_off_table") or 0)
        for r in rows
    )
    s.unsafe_episodes = sum(int(r.get("unsafe") or 0) for r in rows)
    s.model_version_last = int(rows[-1]["model_version"])
    return s


@dataclass
class FleetSummary:
    robots: int
    experts: int
    episodes: int
    finished_episodes: int
    rohe: float
    successes: int
    expert_actions: int
    queries: int
    idle_steps: int
    safety_events: int
    return_mean: float
    steps: int
    # From the experts' logs (-1: no expert printed its summary).
    expert_answered: int = -1
    expert_compute_s: float = float("nan")


def summarize_fleet(robots: list[RobotSummary], experts: int, episodes: int) -> FleetSummary:
    done = [r for r in robots if r.episodes]
    ep = sum(r.episodes for r in robots)
    ret = sum(r.return_mean * r.episodes for r in done) / ep if ep else float("nan")
    successes = sum(r.successes for r in robots)
    actions = sum(r.expert_actions for r in robots)
    return FleetSummary(
        robots=len(robots),
        experts=experts,
        episodes=episodes,
        finished_episodes=ep,
        rohe=rohe(successes, actions),
        successes=successes,
        expert_actions=actions,
        queries=sum(r.queries for r in robots),
        idle_steps=sum(r.idle_steps for r in robots),
        safety_events=sum(r.safety_events for r in robots),
        return_mean=ret,
        steps=sum(r.steps for r in robots),
    )


def robot_line(r: RobotSummary) -> str:
    return (
        f"robot {r.robot}: return_mean={r.return_mean:.3f} queries={r.queries} expert_steps={r.expert_steps} "
        f"idle_steps={r.idle_steps} safety_events={r.safety_events} episodes={r.episodes} "
        f"successes={r.successes} expert_actions={r.expert_actions} fallbacks={r.fallbacks} "
        f"model_version={r.model_version_last}"
    )


def fleet_line(f: FleetSummary) -> str:
    return (
        f"fleet: robots={f.robots} experts={f.experts} episodes={f.episodes} rohe={f.rohe:.3f} "
        f"queries={f.queries} idle_steps={f.idle_steps} safety_events={f.safety_events} "
        f"return_mean={f.return_mean:.3f} successes={f.successes} expert_actions={f.expert_actions} "
        f"finished_episodes={f.finished_episodes} steps={f.steps} expert_answered={f.expert_answered} "
        f"expert_compute_s={f.expert_compute_s:.3f}"
    )


def write_csv(path: Path, robots: list[RobotSummary], fleet: FleetSummary) -> None:
    cols = [f.name for f in fields(RobotSummary)] + ["rohe"]
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in robots:
            w.writerow({**asdict(r), "rohe": rohe(r.successes, r.expert_actions)})
        w.writerow(
            {
                "robot": "fleet",
                "episodes": fleet.finished_episodes,
                "steps": fleet.steps,
                "return_mean": fleet.return_mean,
                "successes": fleet.successes,
                "queries": fleet.queries,
                "expert_steps": sum(r.expert_steps for r in robots),
                "expert_actions": fleet.expert_actions,
                "idle_steps": fleet.idle_steps,
                "safety_events": fleet.safety_events,
                "unsafe_episodes": sum(r.unsafe_episodes for r in robots),
                "fallbacks": sum(r.fallbacks for r in robots),
                "model_version_last": max((r.model_version_last for r in robots), default=0),
                "final_distance_mean": float("nan"),
                "rohe": fleet.rohe,
            }
        )


def net_line(run_dir: Path) -> str | None:
    """Bytes through the veths (DIR/net.csv from fleet.sh): per robot per second, and the learner host's."""
    path = run_dir / "net.csv"
    if not path.is_file():
        return None
    rows = list(csv.DictReader(path.open()))
    robots = [r for r in rows if r["namespace"].startswith("robot_")]
    host = [r for r in rows if r["namespace"] == "host"]
    if not rows:
        return None
    secs = float(rows[0]["seconds"]) or float("nan")
    per_robot = [(int(r["sent_bytes"]) + int(r["received_bytes"])) / secs for r in robots]
    mean = sum(per_robot) / len(per_robot) if per_robot else float("nan")
    host_bps = sum(int(r["sent_bytes"]) + int(r["received_bytes"]) for r in host) / secs
    return (
        f"net: seconds={secs:.1f} bytes_per_robot_per_s={mean:.0f} (sent+received on its veth) "
        f"host_bytes_per_s={host_bps:.0f}"
    )


def report(run_dir: Path, n_robots: int, experts: int, episodes: int) -> tuple[list[RobotSummary], FleetSummary]:
    robots = [summarize_robot(run_dir / f"robot_{i}") for i in range(n_robots)]
    fleet = summarize_fleet(robots, experts, episodes)
    answers = expert_answers(run_dir / "host")
    if answers:
        fleet.expert_answered = sum(n for n, _ in answers.values())
        fleet.expert_compute_s = sum(t for _, t in answers.values())
    write_csv(run_dir / "fleet.csv", robots, fleet)
    return robots, fleet


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim_bridge.fleet_report", description=__doc__.split("\n")[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--robots", type=int, required=True)
    ap.add_argument("--experts", type=int, required=True)
    ap.add_argument("--episodes", type=int, required=True)
    ap.add_argument("--independent", action="store_true", help="the baseline: one expert per robot")
    a = ap.parse_args(argv)
    experts = a.robots if a.independent else a.experts
    robots, fleet = report(a.run_dir, a.robots, experts, a.episodes)
    for r in robots:
        print(robot_line(r))
    net = net_line(a.run_dir)
    if net:
        print(net)
    print(fleet_line(fleet))
    missing = [r.robot for r in robots if r.episodes < a.episodes]
    if missing:
        print(f"fleet: {len(missing)} robot(s) did not finish {a.episodes} episodes: {', '.join(missing)}",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
