"""warm_up compiles what a run uses, so no compilation lands inside a timed stage."""

import subprocess
import sys

SCRIPT = """
from numba.core.registry import CPUDispatcher
from sketchex import kernels
from sketchex.experiment import PAPER_EXPERIMENT, experiment_from_dict
from sketchex.runner import compute

kernels.warm_up()
def signatures():
    return {name: len(f.signatures) for name, f in vars(kernels).items() if isinstance(f, CPUDispatcher)}
before = signatures()
exp = dict(PAPER_EXPERIMENT)
exp["strokes"] = exp["strokes"] + [{"name": "star", "view": "front", "points": [[300, 100], [340, 250], [480, 260], [360, 330], [420, 480], [300, 380], [180, 480], [240, 330], [120, 260], [260, 250]]}]
compute(experiment_from_dict(exp))
after = signatures()
print(sorted(k for k in after if after[k] != before[k]))
"""


def test_warm_up_compiles_every_kernel_a_run_uses():
    r = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]", r.stdout
