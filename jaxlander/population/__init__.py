"""population."""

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

__all__ = ["LEARN_FIELDS", "Outputs", "Population", "STEP_FIELDS", "agent_sharding", "host_rows", "member", "put_member", "split_rows", "stack"]
