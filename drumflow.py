"""drumflow: the stochastic minimal model of granular surface flow in rotating drums.

`import drumflow` is the documented way in (pipeline/api.py): drumflow.run, drumflow.open,
drumflow.load_spec, drumflow.figure, drumflow.log, drumflow.compare. The code lives in the `pipeline` package.
"""
from pipeline import __version__  # noqa: F401
from pipeline.api import compare, figure, load_spec, log, open, run  # noqa: F401,A004

__all__ = ["__version__", "compare", "figure", "load_spec", "log", "open", "run"]
