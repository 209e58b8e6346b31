"""The ``jaxfdi`` command line (nothing in the library imports it)."""

from jaxfdi.cli.main import build_parser, main
