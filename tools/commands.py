"""Subcommands of this part (see facemocap.cli.COMMAND_MODULES). Nothing registered yet."""


def register(sub) -> None:
    pass
