"""The project's experiments on itself, each runnable from the CLI or with ``python -m``:

* :mod:`harness.reproduce`: the paper's Table 1 and frequency sweeps on the virtual
  lab, checked against its findings (``ergorig reproduce``);
* :mod:`harness.bench`: the daemon's cost beside the obvious way (``ergorig bench``);
* :mod:`harness.fault_matrix`: each fault kind injected alone, counted
  (``python -m harness.fault_matrix``, docs/faults.md);
* :mod:`harness.fault_soak`: every fault at random through a long run
  (``python -m harness.fault_soak``).
"""
