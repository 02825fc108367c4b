"""Controllers and reference generators as pure symbolic step functions.

Each has ``state_names``, ``initial_state()`` and a ``step(state, ...)`` returning the command and
the new state; nothing is stored in the object, so a step can be compiled, batched and reused.
"""
