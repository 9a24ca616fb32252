"""``python -m ehakit.study montecarlo|sweep ...`` (the same commands as ``ehakit``)."""

from ehakit.study.cli import app

if __name__ == "__main__":
    app()
