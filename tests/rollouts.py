"""Random-action FetchReach episodes for buffer tests (one helper, shared by the buffer test files)."""

import numpy as np


def random_episode(env, steps: int, seed: int):
    """One episode of ``steps`` random actions from ``env.reset(seed=seed)``.

    Returns obs ``(steps+1, 10)``, achieved goals ``(steps+1, 3)``, the goal ``(3,)``, actions ``(steps, 4)``
    and the env's own step rewards ``(steps,)``.
    """
    o, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    goal = o["desired_goal"]
    obs, ag, acts, rews = [o["observation"]], [o["achieved_goal"]], [], []
    for _ in range(steps):
        a = env.action_space.sample()
        o, r, _, _, _ = env.step(a)
        obs.append(o["observation"])
        ag.append(o["achieved_goal"])
        acts.append(a)
        rews.append(r)
    return np.array(obs), np.array(ag), goal, np.array(acts), np.array(rews)
