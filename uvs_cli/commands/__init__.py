"""The commands of ``uvs``, one module each, registered on ``shell.app`` as they are imported
(uvs_cli.cli imports every one). ``shell`` holds the app, the exit codes and the one-line
error messages; ``format`` what the commands print alike."""
