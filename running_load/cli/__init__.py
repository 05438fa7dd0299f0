"""Command-line tools (argparse) around the core."""
