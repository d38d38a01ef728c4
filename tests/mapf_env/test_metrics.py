"""Episode metrics on scripted step sequences with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from mapf_env.metrics import EpisodeTracker, episode_metrics

F, T = False, True


def _run(on_goal_steps, collisions=None, rewards=None) -> EpisodeTracker:
    tracker = EpisodeTracker(len(on_goal_steps[0]))
    for t, on in enumerate(on_goal_steps):
        n = len(on)
        tracker.update(np.ones(n) if rewards is None else np.asarray(rewards[t], float),
                       np.zeros(n, bool) if collisions is None else np.array(collisions[t]),
                       np.array(on))
    return tracker


def test_costs_makespan_and_sum_of_costs() -> None:
    # agent 0 arrives at step 2 and stays; agent 1 arrives at 1, leaves, comes back at 4;
    # agent 2 arrives at 3 and leaves (not finished: cost = episode length 5)
    tracker = _run([[F, T, F], [T, F, F], [T, F, T], [T, T, F], [T, T, F]])
    assert tracker.costs().tolist() == [2, 4, 5]
    summary = tracker.summary()
    assert summary["makespan"] == 5 and summary["sum_of_costs"] == 11
    assert summary["agent_success"] == 1.0  # all three reached their goal at some point
    assert summary["episode_success"] == 0.0  # never all at once


def test_episode_success_when_all_on_goal_at_once() -> None:
    summary = _run([[F, F], [T, F], [T, T]]).summary()
    assert summary["episode_success"] == 1.0
    assert summary["makespan"] == 3 and summary["sum_of_costs"] == 5


def test_collisions_and_returns_per_agent() -> None:
    tracker = _run([[F, F], [F, F], [F, F]], collisions=[[T, T], [T, F], [F, F]],
                   rewards=[[1, 2], [3, 4], [-1, 0]])
    summary = tracker.summary()
    assert summary["collisions_per_agent"] == pytest.approx(1.5)
    assert summary["return_per_agent"] == pytest.approx(4.5)
    assert summary["agent_success"] == 0.0
    agents = tracker.agent_summaries()
    assert agents[0] == {"return": 3.0, "reached_goal": False,
                         "reached_goal_collision_free": False, "cost": 3.0,
                         "collision_steps": 2, "safe": False, "finished": False,
                         "extra_time": pytest.approx(0.3)}


def test_safe_rate_finish_rate_and_extra_time() -> None:
    # robot 0: arrives at step 2, leaves at 4 (not finished), never in collision (safe);
    # robot 1: hit at step 1, arrives at 3 and stays (finished, not safe);
    # robot 2: never arrives, never hit (safe; extra time counts the whole episode)
    tracker = EpisodeTracker(3, dt=0.5, shortest_times=lambda: np.array([0.25, 2.0, 1.0]))
    on_goal = [[F, F, F], [T, F, F], [T, T, F], [F, T, F]]
    hits = [[F, T, F], [F, F, F], [F, F, F], [F, F, F]]
    for on, hit in zip(on_goal, hits, strict=True):
        tracker.update(np.zeros(3), np.array(hit), np.array(on))
    summary = tracker.summary()
    assert summary["safe_rate"] == pytest.approx(2 / 3)
    assert summary["finish_rate"] == pytest.approx(1 / 3)
    # first arrivals 2 and 3 steps of 0.5 s, robot 2 the episode's 2 s; less the shortest
    # times, robot 1's -0.5 clipped at 0
    assert tracker.extra_times().tolist() == pytest.approx([0.75, 0.0, 1.0])
    assert summary["extra_time"] == pytest.approx(1.75 / 3)
    agents = tracker.agent_summaries()
    assert [a["safe"] for a in agents] == [1.0, 0.0, 1.0]
    assert [a["finished"] for a in agents] == [0.0, 1.0, 0.0]


def test_env_extra_time_uses_the_top_speed_and_the_goal_radius() -> None:
    """A robot driven at full force along x loses time to the top speed's straight line.

    Its extra time is its arrival time less (0.5 - goal_radius) at sqrt(2) * terminal speed.
    """
    import mapf_env
    from mapf_env.orca.dynamics import VelocityModel

    env = mapf_env.parallel_env(n_agents=1, max_cycles=60)
    env.reset(seed=0, options={"agent_positions": [[-0.25, 0.0]],
                               "goal_positions": [[0.25, 0.0]]})
    steps = 0
    while env.agents:
        *_, infos = env.step({"agent_0": np.array([1.0, 0.0])})
        steps += 1
        if infos["agent_0"]["on_goal"]:
            break
    top = np.sqrt(2.0) * VelocityModel.of(env.config).terminal_speed
    expected = steps * 0.1 - (0.5 - env.config.goal_radius) / top
    assert env.episode_summary()["extra_time"] == pytest.approx(expected)
    assert expected > 0


def test_env_extra_time_follows_the_free_space_path_around_a_wall() -> None:
    """A box between start and goal: the shortest time is that of the way around it."""
    from mapf_env.geodesic import path_lengths

    wall = np.array([[-0.05, -0.6, 0.05, 0.6]])
    kwargs = dict(half_size=1.0, agent_radius=0.02, walls=True, discs=np.zeros((0, 3)))
    straight = path_lengths([[-0.3, 0.0]], [[0.3, 0.0]], boxes=np.zeros((0, 4)), **kwargs)
    around = path_lengths([[-0.3, 0.0]], [[0.3, 0.0]], boxes=wall, **kwargs)
    assert straight[0] == pytest.approx(0.6)
    # around the box's end, past its corner with the centre a radius (0.02) off: at least
    # the taut string; on the 8-connected grid (free cells keep r + h/2, h = 0.02) at most
    # 1/cos(22.5 deg) = 1.082 times the taut string kept r + h off, plus a cell
    taut = 2 * np.hypot(0.23, 0.62) + 0.14
    assert around[0] >= taut - 1e-9
    assert around[0] <= 1.0824 * (2 * np.hypot(0.21, 0.64) + 0.18) + 0.02


def _scripted_episode(agents, goals, max_cycles: int) -> dict[str, float]:
    """The end-of-episode metrics of a whole env episode with zero forces.

    The episode runs from a scripted layout; the robots never move (drag only).
    """
    import mapf_env

    env = mapf_env.parallel_env(n_agents=len(agents), max_cycles=max_cycles)
    env.reset(seed=0, options={"agent_positions": agents, "goal_positions": goals})
    while True:
        *_, terminations, truncations, infos = env.step(
            {agent: np.zeros(2) for agent in env.possible_agents})
        if terminations["agent_0"] or truncations["agent_0"]:
            return episode_metrics(infos["agent_0"])


def test_env_episode_everyone_starting_on_goal_ends_at_step_1() -> None:
    metrics = _scripted_episode([[-0.5, 0.0], [0.5, 0.0]], [[-0.5, 0.0], [0.5, 0.0]], 20)
    assert metrics["episode_success"] == 1.0 and metrics["agent_success"] == 1.0
    assert (metrics["makespan"], metrics["sum_of_costs"], metrics["episode_length"]) == (
        1.0, 2.0, 1.0)


def test_env_episode_with_a_robot_that_never_arrives() -> None:
    # robot 0 sits on its goal from the first step; robot 1 never reaches its goal
    metrics = _scripted_episode([[-0.5, 0.0], [0.5, 0.0]], [[-0.5, 0.0], [0.5, 0.6]], 20)
    assert metrics["episode_success"] == 0.0 and metrics["agent_success"] == 0.5
    assert metrics["episode_length"] == 20.0  # truncated at max_cycles
    assert (metrics["makespan"], metrics["sum_of_costs"]) == (20.0, 1.0 + 20.0)


def test_metric_list_names_every_summary_entry() -> None:
    """`mapf_env.metrics.METRICS`, the one list reporters use, is the summary's metrics."""
    from mapf_env.metrics import DIAGNOSTIC_METRICS, METRICS, EpisodeTracker

    tracker = EpisodeTracker(2)
    tracker.update(np.zeros(2), np.zeros(2, bool), np.zeros(2, bool))
    assert set(tracker.summary()) - {"episode_length"} == set(METRICS) | set(DIAGNOSTIC_METRICS)


def test_per_term_returns_add_up_to_the_return() -> None:
    from mapf_env.rewards import RewardTerms

    tracker = EpisodeTracker(2)
    steps = [RewardTerms(np.array([0.1, -0.2]), np.array([-1.0, 0.0]), np.array([0.0, 10.0]),
                         np.array([0.0, 0.0]), np.array([-0.1, 0.0])),
             RewardTerms(np.array([0.3, 0.0]), np.array([-1.0, -1.0]), np.array([10.0, 0.0]),
                         np.array([10.0, 10.0]), np.array([-0.1, -0.1]))]
    for terms in steps:
        tracker.update(terms.total, terms.collision < 0, np.array([T, T]), terms)
    summary = tracker.summary()
    assert summary["return_progress"] == pytest.approx((0.4 - 0.2) / 2)
    assert summary["return_collision"] == pytest.approx(-3.0 / 2)
    assert summary["return_goal"] == pytest.approx(10.0)
    assert summary["return_team"] == pytest.approx(10.0)
    assert summary["return_near_miss"] == pytest.approx(-0.3 / 2)
    total = sum(summary[f"return_{t}"]
                for t in ("progress", "collision", "goal", "team", "near_miss"))
    assert total == pytest.approx(summary["return_per_agent"])


def test_env_episode_metrics_split_the_return_into_its_terms() -> None:
    import mapf_env

    env = mapf_env.parallel_env(n_agents=100, max_cycles=40)
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    sums = dict.fromkeys(("progress", "collision", "goal", "team"), 0.0)
    while env.agents:
        actions = {agent: rng.uniform(-1, 1, 2) for agent in env.agents}
        infos = env.step(actions)[4]
        for info in infos.values():
            for term in sums:
                sums[term] += info[f"reward_{term}"]
    metrics = episode_metrics(next(iter(infos.values())))
    for term, total in sums.items():
        assert metrics[f"return_{term}"] == pytest.approx(total / 100)
    assert metrics["return_collision"] < 0  # 100 random robots in 40 steps do touch


def test_contacts_count_entries_into_collision() -> None:
    # robot 0: one contact of 3 steps; robot 1: two contacts of 1 step; robot 2: none
    collisions = [[T, T, F], [T, F, F], [T, T, F], [F, F, F]]
    summary = _run([[F, F, F]] * 4, collisions=collisions).summary()
    assert summary["contacts_per_agent"] == pytest.approx(3 / 3)
    assert summary["collisions_per_agent"] == pytest.approx(5 / 3)


# --- collision-aware metrics ---------------------------------------------------------------

@pytest.mark.parametrize("k", [1, 2, 3, 4, 5])
def test_a_contact_at_step_k_up_to_the_first_arrival_loses_collision_free_success(k) -> None:
    # robot 0 arrives at step 3 and stays; robot 1 never touches anyone and arrives at step 5.
    # Robot 0 is in collision at step k only: up to and including its arrival (k <= 3) that
    # costs its collision-free success, afterwards (parked on its goal) it does not.
    steps = 5
    on_goal = [[t >= 3, t >= 5] for t in range(1, steps + 1)]
    collisions = [[t == k, False] for t in range(1, steps + 1)]
    tracker = _run(on_goal, collisions=collisions)
    agents = tracker.agent_summaries()
    assert agents[0]["reached_goal"] == 1.0
    assert agents[0]["reached_goal_collision_free"] == (0.0 if k <= 3 else 1.0)
    assert agents[1]["reached_goal_collision_free"] == 1.0
    summary = tracker.summary()
    assert summary["agent_success"] == 1.0
    assert summary["agent_success_collision_free"] == (0.5 if k <= 3 else 1.0)
    assert summary["episode_success"] == 1.0  # both on goal at step 5
    assert summary["episode_success_collision_free"] == 0.0  # a contact before step 5
    assert summary["collision_rate"] == pytest.approx(1 / (2 * steps))


def test_collision_free_episode_success_needs_no_contact_up_to_all_on_goal() -> None:
    clean = _run([[F, F], [T, F], [T, T]], collisions=[[F, F], [F, F], [F, F]]).summary()
    assert clean["episode_success_collision_free"] == 1.0
    assert clean["agent_success_collision_free"] == 1.0
    touched = _run([[F, F], [T, F], [T, T]], collisions=[[F, F], [T, T], [F, F]]).summary()
    assert touched["episode_success"] == 1.0 and touched["episode_success_collision_free"] == 0.0
    # a contact after the first all-on-goal step (the env would have ended the episode there)
    later = _run([[T, T], [T, T]], collisions=[[F, F], [T, T]]).summary()
    assert later["episode_success_collision_free"] == 1.0


def test_never_arriving_robots_are_not_collision_free_successes() -> None:
    summary = _run([[F, T], [F, T]]).summary()
    assert summary["agent_success"] == summary["agent_success_collision_free"] == 0.5
    assert summary["collision_rate"] == 0.0


def test_collision_rate_is_the_fraction_of_robot_steps_in_collision() -> None:
    collisions = [[T, T, F], [T, F, F], [T, T, F], [F, F, F]]
    summary = _run([[F, F, F]] * 4, collisions=collisions).summary()
    assert summary["collision_rate"] == pytest.approx(5 / (3 * 4))
    assert summary["collision_rate"] == pytest.approx(summary["collisions_per_agent"] / 4)


def _graze_episode(offset: float, **options) -> tuple[list[int], dict, list[dict]]:
    """Robot 0 sits on its goal at the origin; robot 1 drives past it, `offset` to the side.

    Returns the steps at which robot 1 was in collision, the team metrics and the own ones.
    """
    import mapf_env
    from mapf_env.metrics import own_metrics

    env = mapf_env.parallel_env(n_agents=2, max_cycles=80, **options)
    observations, _ = env.reset(seed=0, options={
        "agent_positions": [[0.0, 0.0], [-0.3, offset]],
        "goal_positions": [[0.0, 0.0], [0.3, offset]]})
    contacts, step = [], 0
    while env.agents:  # straight at the goal: no avoidance
        actions = {a: np.clip(8.0 * o[:2], -1.0, 1.0) for a, o in observations.items()}
        observations, _, _, _, infos = env.step(actions)
        step += 1
        if infos["agent_1"]["in_collision"]:
            contacts.append(step)
    return contacts, episode_metrics(infos["agent_0"]), [own_metrics(i) for i in infos.values()]


def test_env_scene_a_robot_pushing_past_a_parked_one_is_not_a_collision_free_success() -> None:
    contacts, team, own = _graze_episode(0.03)  # centres 0.03 apart sideways: they touch
    assert contacts, "the scene must have a contact"
    assert team["episode_success"] == 1.0 and team["agent_success"] == 1.0
    # robot 0 arrived at step 1, before the contact; robot 1 touched it on its way
    assert own[0]["reached_goal_collision_free"] == 1.0
    assert own[1]["reached_goal_collision_free"] == 0.0
    assert team["agent_success_collision_free"] == 0.5
    assert team["episode_success_collision_free"] == 0.0
    assert team["collision_rate"] == pytest.approx(len(contacts) / team["episode_length"])
    contacts, team, own = _graze_episode(0.1)  # clear of each other
    assert not contacts
    assert team["agent_success_collision_free"] == team["episode_success_collision_free"] == 1.0
