"""The project's design notes (``design-notes.md``), shipped in the wheel as the package ``codegen.docs``.

The generated files, the code and the report cite them as ``docs/design-notes.md#<anchor>`` (their
path in the repository); an installed copy is at :func:`design_notes_path`.
"""

from importlib.resources import files
from importlib.resources.abc import Traversable


def design_notes_path() -> Traversable:
    """The installed ``design-notes.md`` (a resource of this package)."""
    return files(__name__) / "design-notes.md"
