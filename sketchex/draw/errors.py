"""What the drawing server answers a request it refuses (the session's and the live
simulation's, apart from both so that neither imports the other for it)."""


class RequestError(ValueError):
    """A request the session refuses: ``status`` (4xx) and a one-line reason."""

    def __init__(self, status: int, reason: str):
        super().__init__(reason)
        self.status = status
