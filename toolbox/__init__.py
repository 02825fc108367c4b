"""Design, analyse and verify the controllers of wheeled mobile robots.

Kept import-light on purpose: ``toolbox --help`` must not pay for CasADi or python-control.
"""

__version__ = "0.1.0"
