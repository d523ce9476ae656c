"""The one exception type for bad input (an option, a scenario field, a campaign folder).

Its message names the option or field and the problem. The command line answers it with
a one-line error and exit code 2; any other exception is a fault, shown with its traceback.
"""


class InputError(ValueError):
    """Bad input: the message names the option or field and what is wrong with it."""
