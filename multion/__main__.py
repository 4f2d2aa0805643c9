"""``python -m multion <command>`` (also what ``torchrun -m multion train ...`` runs)."""

from multion.cli import main

if __name__ == "__main__":
    main()
