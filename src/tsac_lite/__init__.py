"""tsac_lite: Task-Specific Action Correction (TSAC) and the multi-task SAC baselines on Meta-World v3.

Threads: a training alone on the machine uses torch's default, a thread per core, with OpenMP's own waiting policy
(threads spin briefly between parallel regions, then sleep); one that starts while another training of this package
runs takes one thread (``tsac_lite.threads``), and a study's parallel workers take one thread each and let theirs
sleep while they wait (``OMP_WAIT_POLICY=PASSIVE``). ``benchmarks/throughput.py`` measures each case.
"""

__version__ = "0.1.0"
