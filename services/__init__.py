"""The processes and the command line: everything here may import `shared`, never the reverse.

Two layers; a module imports its own layer and the ones below, never one above
(tests/test_layout.py):

- the services and their plumbing: `actor/`, `learner/`, `curriculum/` and `evaluator/` (thin I/O
  shells around `shared`: main loop, bus, metrics; `evaluator.client` is the evaluator's own
  client, `bobmimic metrics`), `common` (files, signals, bus connection), `flags` (the services'
  flags, made from their config dataclasses), `statusline` and `supervise` (what `up` watches and
  restarts);
- the commands above them: `cli` (the `bobmimic` entry point, ``python -m services.cli``), `up`,
  `play`, `evaluate`, `bench/`, `distill`, `gallery` and `chaos`.
"""

import os

# One process per core (an actor is one core's worth of work): numpy's OpenBLAS must not start
# threads of its own. They busy-wait after every matrix product (the actor's policy) and take
# the core from MuJoCo: one actor of 16 environments ran about 12 % faster with one BLAS thread
# in a scratch profile, with the same trajectories (at 32, `bench actor` shows no difference).
# OpenBLAS reads this once, when numpy first loads; every `bobmimic` process imports this
# package first, and the processes it starts inherit the setting.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
