"""Packs the add-on for Blender's installer: python3 blender_addon/make_zip.py [OUT.zip]

The zip holds the folder upres_blender/ (installable with Edit > Preferences > Add-ons >
Install in Blender 3.4 to 4.1, and with Install from Disk as an extension in 4.2+, which reads
blender_manifest.toml). Default output: upres_blender.zip in the current directory.
"""

import os
import sys
import zipfile

HERE = os.path.dirname(os.path.abspath(__file__))
PACKAGE = "upres_blender"


def main():
    out = os.path.abspath(sys.argv[1] if len(sys.argv) > 1 else PACKAGE + ".zip")
    src = os.path.join(HERE, PACKAGE)
    tmp = out + ".tmp"
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for name in sorted(os.listdir(src)):
            if name.endswith((".py", ".toml")):
                z.write(os.path.join(src, name), os.path.join(PACKAGE, name))
    os.replace(tmp, out)
    print(out)


if __name__ == "__main__":
    main()
