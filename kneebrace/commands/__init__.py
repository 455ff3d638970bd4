"""One module per ``kneebrace`` command: ``add_arguments(parser)`` and ``run(args) -> int``."""

__all__: list[str] = []
