"""Execute notebooks in place so the committed copies show their outputs.

Usage: python notebooks/execute.py [notebook.ipynb ...]   (default: all of them; full sizes)
"""

import pathlib
import sys

import nbformat
from nbclient import NotebookClient

here = pathlib.Path(__file__).parent
paths = [pathlib.Path(p) for p in sys.argv[1:]] or sorted(here.glob("*.ipynb"))
for path in paths:
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=1800, kernel_name="python3",
                   resources={"metadata": {"path": str(here)}}).execute()
    nbformat.write(nb, path)
    print("executed", path)
