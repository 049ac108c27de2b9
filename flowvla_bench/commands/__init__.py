"""The CLI's subcommands, one module per family; ``flowvla_bench.cli`` gathers them.

The top floor with ``experiments``: a command module may import any layer below."""
