"""A population: P agents of one Agent on a stacked state, vmapped, jitted, donated and sharded
(vmapped.py), crossing the jit boundary as a few arrays (packing.py). The package re-exports
vmapped.py's names."""

from jaxlander.population.vmapped import (
    LEARN_FIELDS,
    STEP_FIELDS,
    Outputs,
    Population,
    agent_sharding,
    host_rows,
    member,
    put_member,
    split_rows,
    stack,
)

__all__ = [
    "LEARN_FIELDS",
    "Outputs",
    "Population",
    "STEP_FIELDS",
    "agent_sharding",
    "host_rows",
    "member",
    "put_member",
    "split_rows",
    "stack",
]
