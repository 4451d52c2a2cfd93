"""`python -m prefmorl_cli` is the `prefmorl` command."""

from prefmorl_cli.cli import app

app(prog_name="prefmorl")
