"""sketchex: sketched example shapes for example-based elastic simulation."""

__version__ = "0.1.0"


def _full_width_vectors() -> None:
    """Let LLVM use the full 512-bit vectors where the processor has AVX-512: it prefers 256
    there by default (``prefer-256-bit``), and the step's vector loops (the rotations, the
    goals' blend) run 8 doubles at a time instead of 4. Measured on this project's 2-core
    machine (Sapphire Rapids): Koyama's box about 3% faster on one thread (medians of 36
    runs, alternated), with his examples and without. Set before numba
    compiles anything, once per process; a numba setting of the user's
    (``NUMBA_CPU_FEATURES``, ``NUMBA_CPU_NAME``) is left alone (set ``NUMBA_CPU_FEATURES`` to
    the host's features to keep 256)."""
    import os
    import sys

    if "NUMBA_CPU_FEATURES" in os.environ or "NUMBA_CPU_NAME" in os.environ:
        return
    try:
        import llvmlite.binding as ll

        features = ll.get_host_cpu_features()
    except Exception:  # no llvmlite to ask: numba's defaults
        return
    if not features.get("avx512f"):
        return
    os.environ["NUMBA_CPU_FEATURES"] = features.flatten() + ",-prefer-256-bit"
    if "numba" in sys.modules:  # already imported: it has read its settings
        from numba.core import config

        config.CPU_FEATURES = os.environ["NUMBA_CPU_FEATURES"]


_full_width_vectors()
