"""Run in a notebook's kernel at its start (tests/test_notebooks.py passes this file).

Every pyplot figure the notebook shows is checked with
:func:`stereotriax.plot.figure_problems` as the inline backend prints it, and what is
found is appended, one JSON line per figure, to the file named by the environment
variable ``STEREOTRIAX_FIGURE_PROBLEMS``. Detached figures (the run report that
``stereotriax run`` writes inside a notebook) are not the notebook's and are skipped;
tests/test_figures.py checks those. The inline display crops to the drawn content, so
text beyond the figure's edge is not a problem here.
"""


def _check_shown_figures():
    import json
    import os

    import matplotlib.backend_bases

    path = os.environ.get("STEREOTRIAX_FIGURE_PROBLEMS")
    if not path:
        return
    canvas = matplotlib.backend_bases.FigureCanvasBase
    print_figure = canvas.print_figure

    def checked(self, *args, **kwargs):
        if getattr(self, "manager", None) is not None:  # pyplot's: a figure shown
            from IPython import get_ipython

            from stereotriax.plot import figure_problems

            problems = figure_problems(self.figure, outside=False)
            if problems:
                shell = get_ipython()
                cell = shell.execution_count if shell is not None else None
                with open(path, "a", encoding="utf-8") as fh:
                    fh.write(json.dumps({"cell": cell, "problems": problems}) + "\n")
        return print_figure(self, *args, **kwargs)

    canvas.print_figure = checked


_check_shown_figures()
del _check_shown_figures
