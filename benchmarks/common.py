"""What the benchmark scripts share: CPU seconds of a run and a ``--name value`` option."""

import resource


def cpu_seconds() -> float:
    """CPU seconds (user + system) of this process and of its finished child processes."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def option(args: list, name: str, default=None):
    """The value after ``name`` in ``args`` (both removed from the list), else ``default``."""
    if name not in args:
        return default
    k = args.index(name)
    value = args[k + 1]
    del args[k:k + 2]
    return value
