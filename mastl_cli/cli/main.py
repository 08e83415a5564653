"""Console entry point `mastl`."""

from mastl_cli.cli.app import app


def main() -> None:
    app(prog_name="mastl")


if __name__ == "__main__":
    main()
