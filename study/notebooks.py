"""Execute the jupytext percent-format notebooks of ``notebooks/`` with papermill.

The ``.py`` files are the only committed form. At run time each is converted to ``.ipynb`` with the
project's kernel (registered inside the venv by ``make install``) and executed by papermill with injected
parameters; the executed notebook is written next to the outputs it produced. An executed notebook depends
only on what it computed: paths inside the repository are passed and recorded relative to it, cell ids are
numbered, and papermill's and the kernel's wall-clock timestamps are dropped, so that executing it again on
the same inputs, in any clone, writes the same bytes.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

from study import design

KERNEL = "sac-her"


def ensure_kernel() -> str:
    """Register the venv's Python as the ``sac-her`` Jupyter kernel if it is not registered yet."""
    from jupyter_client.kernelspec import KernelSpecManager, NoSuchKernel

    try:
        KernelSpecManager().get_kernel_spec(KERNEL)
    except NoSuchKernel:
        from ipykernel.kernelspec import install

        install(kernel_name=KERNEL, display_name=f"Python ({KERNEL})", prefix=sys.prefix)
    return KERNEL


def execute_notebook(name: str, output: Path, parameters: dict[str, Any], log_output: bool = False) -> Path:
    """Execute ``notebooks/<name>.py`` with ``parameters`` and write the executed notebook to ``output``.

    The executed notebook is first written to a temporary name and renamed when papermill succeeds, so a
    failed execution leaves the error notebook at ``<output>.failed.ipynb`` and never a misleading output.
    An interrupted one (Ctrl-C, or a SIGTERM the CLI raises as one) leaves no temporary behind, and a temporary
    that an earlier, killed execution left is removed first. Raises ``papermill.PapermillExecutionError`` when a
    cell fails.
    """
    import jupytext
    import papermill

    kernel = ensure_kernel()
    nb = jupytext.read(design.NOTEBOOKS_DIR / f"{name}.py")
    nb.metadata["kernelspec"] = {"name": kernel, "display_name": f"Python ({kernel})", "language": "python"}
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    src = output.with_name(f".{output.stem}.src.ipynb")
    tmp = output.with_name(f".{output.stem}.tmp.ipynb")
    failed = output.with_name(f"{output.stem}.failed.ipynb")
    tmp.unlink(missing_ok=True)  # left by an execution killed before it could clean up
    try:
        jupytext.write(nb, src, fmt="ipynb")
        try:
            papermill.execute_notebook(
                str(src),
                str(tmp),
                parameters=repo_relative(parameters),
                kernel_name=kernel,
                cwd=str(design.REPO_ROOT),
                progress_bar=False,
                log_output=log_output,
            )
        except Exception:
            if tmp.exists():
                tmp.replace(failed)
            raise
        drop_timings(tmp, name, output)
        tmp.replace(output)
    finally:  # however it ends (an interrupt is no Exception): no temporary is left next to the output
        src.unlink(missing_ok=True)
        tmp.unlink(missing_ok=True)
    failed.unlink(missing_ok=True)
    return output


TIMING_KEYS = ("start_time", "end_time", "duration")
"""papermill's wall-clock fields, in the notebook's and in every cell's ``metadata.papermill``."""


def repo_relative(parameters: dict[str, Any]) -> dict[str, Any]:
    """``parameters`` with every absolute path inside the repository made relative to it (papermill runs the
    kernel with the repository as its working directory, so they name the same files)."""
    return {
        k: design.rel_path(Path(v)) if isinstance(v, str) and os.path.isabs(v) else v for k, v in parameters.items()
    }


def drop_timings(path: Path, name: str, output: Path) -> None:
    """Rewrite the executed notebook ``path`` without wall-clock timestamps (papermill's start/end/duration,
    the kernel's ``metadata.execution`` message times), with cell ids numbered in order instead of random, and
    with its input/output paths as the repository names them, atomically."""
    import nbformat

    from study.runs import atomic_write_bytes

    nb = nbformat.read(path, as_version=4)
    meta = nb.metadata.get("papermill", {})
    for key in TIMING_KEYS:
        meta.pop(key, None)
    meta["input_path"] = f"notebooks/{name}.py"
    meta["output_path"] = design.rel_path(output)
    for i, cell in enumerate(nb.cells):
        cell["id"] = f"cell-{i}"  # not the random ids of nbformat and papermill
        cell.metadata.pop("execution", None)
        for key in TIMING_KEYS:
            cell.metadata.get("papermill", {}).pop(key, None)
    atomic_write_bytes(path, nbformat.writes(nb).encode())
