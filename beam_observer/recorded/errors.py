"""The error of recorded data, `BagError`, and `one_line` for what it echoes (docs/replay.md)."""


class BagError(Exception):
    """A bag (or an argument about one) that cannot be used: one line for the user."""


def one_line(text, limit=200):
    """
    Return ``str(text)`` as one printable line of at most `limit` characters.

    Control characters (newlines, NUL, escapes) are escaped as ``repr``
    writes them, so that text taken from a file cannot break or forge a line.
    """
    text = ''.join(c if c.isprintable() else repr(c)[1:-1] for c in str(text))
    return text if len(text) <= limit else text[:limit - 3] + '...'
