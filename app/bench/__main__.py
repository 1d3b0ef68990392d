"""``python -m app.bench [throughput|viewer|accuracy|stress|all]``: as ``antspin bench``."""

from . import main

if __name__ == "__main__":
    raise SystemExit(main())
