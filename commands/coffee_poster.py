"""Write scikit-image's public-domain `coffee` photo (600 x 400 px) as a poster image.

    .venv/bin/python commands/coffee_poster.py OUT.png

The one place `refine_rows.sh` and `photo_rows.sh` get their photo poster from. It needs
scikit-image, which vitvs itself does not: `.venv/bin/pip install -e '.[photo]'`. An existing
file is left as it is (servo-sim compares a resumed row's poster by its pixels).
"""

import sys
from pathlib import Path


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("coffee_poster: usage: coffee_poster.py OUT.png", file=sys.stderr)
        return 2
    out = Path(argv[0])
    if out.is_file():
        return 0
    try:
        import skimage.data
    except ImportError:
        print(
            "coffee_poster: the coffee poster needs scikit-image: "
            ".venv/bin/pip install -e '.[photo]' (or give a poster image of your own)",
            file=sys.stderr,
        )
        return 2
    from vitvs_cli.errors import VitvsError
    from vitvs_cli.io import write_image

    try:
        write_image(out, skimage.data.coffee())  # RGB; written whole or not at all
    except VitvsError as e:
        print(f"coffee_poster: {e}", file=sys.stderr)
        return 1
    print(f"coffee_poster: wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
