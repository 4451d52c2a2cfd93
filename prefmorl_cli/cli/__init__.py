"""The `prefmorl` command: Typer app, options generated from the config, episode playback."""
