"""``python -m uvs_cli`` runs the ``uvs`` command line."""

from uvs_cli.cli import app

if __name__ == "__main__":
    app(prog_name="uvs")
