"""``python -m agents.study``: the pz-study command."""

from agents.study.cli import main

if __name__ == "__main__":
    main()
