"""Build hook: ship templates/, examples/ and docs/ inside the package as twsbgen/_data/.

They stay at the top of the source tree (where the checkout and `make regenerate` use them);
a wheel gets a copy under twsbgen/_data/<kind>/, which twsbgen.resources reads with
importlib.resources. All other metadata is in pyproject.toml.
"""

from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

# docs/: the Markdown and the example scripts beside it (docs/examples/notebook.py)
DATA = {"templates": ("*.j2",), "examples": ("*.toml", "*.py"), "docs": ("*.md", "*.py")}


class build_py_with_data(build_py):
    def run(self):
        super().run()
        if getattr(self, "editable_mode", False):
            return          # an editable install reads the source tree itself
        root = Path(__file__).resolve().parent
        for kind, patterns in DATA.items():
            for pattern in patterns:
                for source in sorted((root / kind).rglob(pattern)):
                    relative = source.relative_to(root)
                    target = Path(self.build_lib) / "twsbgen" / "_data" / relative
                    self.mkpath(str(target.parent))
                    self.copy_file(str(source), str(target))


setup(cmdclass={"build_py": build_py_with_data})
