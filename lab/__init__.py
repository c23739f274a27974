"""lab: a laboratory for Takahashi (2002), self-construction of state spaces for vision-based learning."""

__version__ = "0.1.0"


def _register() -> None:
    from lab.envs import register_all

    register_all()


_register()
