"""Generated C, the compiler cache and the thread pool: moved to the domain-free layer,
:mod:`dob_design.rigorous.compiled`; this name stays for existing imports."""

from ..rigorous.compiled import (BUILD_LOG, build_library, c_source, cache_dir, pool,
                                 reset_pool, split_runs, threads)

__all__ = ["build_library", "cache_dir", "BUILD_LOG", "c_source", "pool", "threads", "split_runs",
           "reset_pool"]
