"""The one error type that decoding raises."""


class DecodeError(ValueError):
    """A payload could not be decoded into the expected message.

    Attributes:
        key: the key expression the payload arrived on.
        field: dotted path of the offending field, or ``"<payload>"`` for the envelope.
        problem: what is wrong with it.
    """

    def __init__(self, key: str, field: str, problem: str) -> None:
        self.key = key
        self.field = field
        self.problem = problem
        super().__init__(f"{key}: field '{field}': {problem}")
