"""The ``hil`` subcommands that have no module of their own elsewhere: each module has ``register(sub)``.

:mod:`hil.cli` imports a command's module only when that command runs, so ``hil --help`` stays fast.
"""

__all__: list[str] = []
