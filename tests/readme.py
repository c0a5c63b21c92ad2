"""The README's code snippets, for the tests that execute them as written."""

import re
from pathlib import Path

README = Path(__file__).parents[1] / "README.md"


def readme_snippet(section: str) -> str:
    """The first ``python`` code block after the README heading ``section`` (e.g. ``"## ..."``)."""
    text = README.read_text()
    return re.search(r"```python\n(.*?)```", text[text.index(section):], re.S).group(1)
