"""The timing loop shared by the PyTorch baseline scripts next to this file."""
import statistics
import time


def median_time(fn, runs):
    """Median, min and max seconds of `runs` calls of `fn`, after one untimed warm-up call."""
    fn()
    ts = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), min(ts), max(ts)
