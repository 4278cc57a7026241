"""Execute a notebook headless and save the executed copy; exit non-zero if any cell fails.

    TAILSAFE_RUNS=runs python notebooks/execute.py [NOTEBOOK] [OUTPUT]

NOTEBOOK defaults to notebooks/runs.ipynb; it runs with notebooks/ as its working directory and
sees the environment (TAILSAFE_RUNS, TAILSAFE_FIGURES, TAILSAFE_ALPHA). OUTPUT defaults to
runs.executed.ipynb in the figures folder ($TAILSAFE_FIGURES, else $TAILSAFE_RUNS/figures, else
runs/figures). .ci/run uses this; it needs only nbclient, nbformat and ipykernel
(notebooks/requirements.txt), not the jupyter meta-package.
"""

import os
import sys
from pathlib import Path

import nbformat
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError

HERE = Path(__file__).resolve().parent


def main() -> int:
    notebook = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE / "runs.ipynb"
    if len(sys.argv) > 2:
        output = Path(sys.argv[2])
    else:
        runs = Path(os.environ.get("TAILSAFE_RUNS") or HERE.parent / "runs")
        output = Path(os.environ.get("TAILSAFE_FIGURES") or runs / "figures") / f"{notebook.stem}.executed.ipynb"
    nb = nbformat.read(notebook, as_version=4)
    client = NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(notebook.resolve().parent)}}
    )
    failed = None
    try:
        client.execute()
    except CellExecutionError as e:
        failed = e
    output.parent.mkdir(parents=True, exist_ok=True)
    nbformat.write(nb, output)
    if failed is not None:
        print(f"{notebook}: a cell failed (executed copy with the error: {output})\n{failed}", file=sys.stderr)
        return 1
    print(f"{notebook}: every cell ran; executed copy: {output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
