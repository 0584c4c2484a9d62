"""Camera datasets converted into the contract's recording file: PNG folders and the Stanford files."""


class FormatError(ValueError):
    """A dataset file or folder that cannot be converted; the message is one sentence."""
