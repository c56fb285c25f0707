"""The ShiftBench application: the ``shiftbench`` command (:mod:`.cli`, :mod:`.commands`) and the main job that
trains RL2 and DiAMetR on a suite, scores every split and publishes the leaderboard (:mod:`.reproduce`).

It sits above every other package (shiftbench <- baselines <- diametr <- leaderboard <- shiftbench_app): the
leaderboard scores and publishes whatever agent it is given, and only the application knows which methods to train.
"""
