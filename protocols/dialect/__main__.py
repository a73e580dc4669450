"""``python -m protocols.dialect``: regenerate ``eulerfl.py`` from ``eulerfl.xml``."""

from protocols.dialect import main

main()
