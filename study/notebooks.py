"""Execute the jupytext percent-format notebooks of ``notebooks/`` with papermill.

The ``.py`` files are the only committed form. At run time each is converted to ``.ipynb`` with the
project's kernel (registered inside the venv by ``make install``) and executed by papermill with injected
parameters; the executed notebook is written next to the outputs it produced.
"""

from __future__ import annotations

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
    Raises ``papermill.PapermillExecutionError`` when a cell fails.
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
    jupytext.write(nb, src, fmt="ipynb")
    try:
        papermill.execute_notebook(
            str(src),
            str(tmp),
            parameters=parameters,
            kernel_name=kernel,
            cwd=str(design.REPO_ROOT),
            progress_bar=False,
            log_output=log_output,
        )
    except Exception:
        if tmp.exists():
            tmp.replace(failed)
        raise
    finally:
        src.unlink(missing_ok=True)
    tmp.replace(output)
    failed.unlink(missing_ok=True)
    return output
