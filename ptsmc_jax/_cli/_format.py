"""The help format every ``ptsmc`` sub-command shares."""

import argparse


class HelpFormatter(argparse.HelpFormatter):
    """Every option's help ends with its default, once: ``(default: X)`` is added unless the
    help already names a default or the option has none (``None``, flags)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        none = action.default is None or action.default is False
        if "default" in text or none or action.default == argparse.SUPPRESS:
            return text
        if action.option_strings and action.nargs != 0:
            return f"{text} (default: %(default)s)"
        return text
