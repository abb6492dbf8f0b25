"""warm_up compiles what a run uses, so no compilation lands inside a timed stage, and a
second process loads every build from numba's disk cache."""

import subprocess
import sys

SCRIPT = """
import importlib
from numba.core.registry import CPUDispatcher
from sketchex.warmup import KERNEL_MODULES, warm_up
from sketchex.experiment.schema import paper_experiment_data, experiment_from_dict
from sketchex.experiment.runner import compute

warm_up()
modules = [importlib.import_module(m) for m in KERNEL_MODULES]
def signatures():
    return {mod.__name__ + "." + name: len(f.signatures) for mod in modules for name, f in vars(mod).items() if isinstance(f, CPUDispatcher)}
before = signatures()
exp = paper_experiment_data()
exp["strokes"] = exp["strokes"] + [{"name": "star", "view": "front", "points": [[300, 100], [340, 250], [480, 260], [360, 330], [420, 480], [300, 380], [180, 480], [240, 330], [120, 260], [260, 250]]}]
compute(experiment_from_dict(exp))
after = signatures()
print(sorted(k for k in after if after[k] != before[k]))
"""


def test_warm_up_compiles_every_kernel_a_run_uses():
    r = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]", r.stdout


RELOAD = """
import importlib
from numba.core.registry import CPUDispatcher
from sketchex.warmup import KERNEL_MODULES, warm_up

warm_up()
modules = [importlib.import_module(m) for m in KERNEL_MODULES]
print(sorted(mod.__name__ + "." + name for mod in modules for name, f in vars(mod).items()
             if isinstance(f, CPUDispatcher) and sum(f.stats.cache_misses.values())))
"""


def test_a_second_process_compiles_nothing():
    for _ in range(2):  # the first may compile (and writes the cache); the second must not
        r = subprocess.run([sys.executable, "-c", RELOAD], capture_output=True, text=True, timeout=900)
        assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]", r.stdout  # a build that cannot be cached recompiles in every run
