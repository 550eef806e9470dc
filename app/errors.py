"""Errors shown to users as one line; importing this module loads nothing heavy (JAX must not start
before ``ges-drs bench sims`` has set its host device count)."""


class ConfigError(Exception):
    """An invalid setting; the message names the flag, the value and the valid range.

    Deliberately not a ``ValueError``: tyro would catch that and print it truncated inside a box, where
    ``ges-drs`` prints it as one line and exits with 2.
    """


def flag(field_name: str) -> str:
    """The command-line flag of a config field, as tyro spells it: ``sim_lr`` -> ``--sim-lr``."""
    return "--" + field_name.replace("_", "-")
