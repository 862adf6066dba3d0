"""Tasks for the execution tests (top-level, so that spawned worker processes can import them)."""

import math
import os


def square_task(context, x):
    """outcome y = offset + x^2; raises for x == context['fail'] (a forced failure)."""
    if context and x == context.get("fail"):
        raise RuntimeError(f"forced failure at x = {x}")
    if context and x == context.get("interrupt"):
        raise KeyboardInterrupt
    if context and context.get("log"):
        with open(context["log"], "a") as fh:
            fh.write(f"{x}\n")
    return {"outcomes": {"y": context.get("offset", 0.0) + x * x, "pid": os.getpid()}}


def ishigami_task(context, x, a=7.0, b=0.1):
    """Ishigami function; returns None (not converged) where context lists the sample's first coordinate."""
    y = math.sin(x[0]) + a * math.sin(x[1]) ** 2 + b * x[2] ** 4 * math.sin(x[0])
    return {"outcomes": {"y": y, "x1_only": math.sin(x[0])}}
