"""``python -m armtrack`` runs the command-line interface."""

from armtrack.cli import main

if __name__ == "__main__":
    main()
