"""`python -m prefmorl_cli` is the `prefmorl` command."""

from prefmorl_cli.cli.app import app

app(prog_name="prefmorl")
