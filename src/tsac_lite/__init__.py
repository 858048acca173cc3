"""tsac_lite: Task-Specific Action Correction (TSAC) and the multi-task SAC baselines on Meta-World v3.

Threads: a training alone on the machine keeps the threads it started with (torch's default, a thread per core) and
OpenMP's own waiting policy (threads spin briefly between parallel regions, then sleep); while another training of
this package runs, a run with ``torch_threads = 0`` takes one thread (``tsac_lite.threads``, looked at every episode
boundary), and a study's parallel workers take one thread each and let theirs sleep while they wait
(``OMP_WAIT_POLICY=PASSIVE``). ``benchmarks/throughput.py --only-threads`` measures each case.
"""

__version__ = "0.1.0"
