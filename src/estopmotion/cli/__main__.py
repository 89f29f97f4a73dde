"""``python -m estopmotion.cli ...``: the same as the ``estopmotion`` command."""
from . import entry

entry()
