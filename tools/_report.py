"""What the benchmark tools share: printing a report and writing it whole or not at all."""

import os


def publish(text: str, path: str = "") -> None:
    """Print text, and if path is given write it there through a temporary file, so that an
    interrupted run never leaves half a table."""
    print(text)
    if path:
        with open(path + ".part", "w") as f:
            f.write(text)
        os.replace(path + ".part", path)
