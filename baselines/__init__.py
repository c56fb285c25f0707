"""Agents to score against: RL2 (recurrent SAC; RecurrentPPO), VariBAD, HyperX, SAC, scripted searcher, oracle.

So far: :class:`baselines.vec_env.SB3VecEnv`, the adapter that runs ShiftBench's native vector envs under sb3.
"""
