"""lab: a laboratory for Takahashi (2002), self-construction of state spaces for vision-based learning."""

__version__ = "0.1.0"


def _register() -> None:
    from gymnasium.envs.registration import register, registry

    if "lab/Soccer-v0" not in registry:
        register(id="lab/Soccer-v0", entry_point="lab.env:SoccerEnv")


_register()
