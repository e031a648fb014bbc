"""Exceptions shared by every node. Each carries the context needed to act on it."""


class CellError(Exception):
    """Base class of every error raised by pick_place_cell code."""


class CellDescriptionError(CellError):
    """The cell description file is missing, malformed or has an invalid value.

    The message names the file, the key path (``bins.source.inner_size_m[2]``), the value found
    and what is allowed, so one line tells the user what to fix.
    """

    def __init__(self, file_path: str, key_path: str, value: object, allowed: str):
        self.file_path = file_path
        self.key_path = key_path
        self.value = value
        self.allowed = allowed
        super().__init__(
            f"{file_path}: key '{key_path}' has value {value!r}; allowed: {allowed}"
        )


class ParameterError(CellError):
    """A ROS parameter has an invalid value."""

    def __init__(self, node_name: str, name: str, value: object, allowed: str):
        self.node_name = node_name
        self.name = name
        self.value = value
        self.allowed = allowed
        super().__init__(
            f"node '{node_name}': parameter '{name}' has value {value!r}; allowed: {allowed}"
        )


class MessageConversionError(CellError):
    """A ROS message cannot be converted to arrays (wrong sizes, encoding, NaN, ...)."""
