"""One outcome enumeration for every integrator, with one message per outcome.

Kernels return a Status (numba compiles IntEnum members to constants and keeps its cache);
study drivers turn a failure into a refusal that names the spec key to change, with the
message from MESSAGES.
"""
from __future__ import annotations

from enum import IntEnum


class Status(IntEnum):
    OK = 0            # the path reached the end of its segment, or the avalanche was decided
    TIME_LIMIT = 1    # t_max reached before the flow stopped or settled
    UNSTABLE = 2      # the step is beyond the integrator's stability limit somewhere on the path
    DOMAIN_EXIT = 3   # phi reached the domain bound (the pile would be upside down)
    STOPPED = 4       # a path meant to stay in continuous flow stopped (accuracy ensembles)


MESSAGES = {
    Status.OK: "finished",
    Status.TIME_LIMIT: "t_max was reached before the flow stopped or settled",
    Status.UNSTABLE: "the step is beyond the stability limit of the integrator",
    Status.DOMAIN_EXIT: "phi left the model's domain",
    Status.STOPPED: "a path meant to stay in continuous flow stopped",
}


def message(status) -> str:
    return MESSAGES[Status(status)]
