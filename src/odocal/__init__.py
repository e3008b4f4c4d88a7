"""odocal: distributed odometry calibration for fleets of Pololu 3pi+ robots.

The project's folders are installed under this package: ``schemas/`` as :mod:`odocal.schemas`,
``agent/`` as :mod:`odocal.agent`, ``coordinator/`` as :mod:`odocal.coordinator` and
``simswarm/`` as :mod:`odocal.simswarm`. This folder, ``src/odocal/``, holds the package's own
files and one link per subpackage (``src/odocal/schemas -> ../../schemas``, ...), so the project
is a plain src layout: a wheel copies the files behind the links, an editable install puts
``src/`` on ``sys.path`` (one ``.pth`` line, no import hook), and no folder named ``odocal`` sits
in the repository's root to shadow the installed package when a command runs from there.

``__version__`` is the one place the version is written: ``pyproject.toml`` reads it
(``[tool.setuptools.dynamic]``); every command's ``--version`` and the agent's ``info`` print it.
"""

__version__ = "0.1.0"
