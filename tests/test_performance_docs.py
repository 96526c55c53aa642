"""Every number of the README's performance and precision tables comes from the stored results."""

import importlib.util
import os

ROOT = os.path.join(os.path.dirname(__file__), "..")


def test_readme_performance_section_matches_stored_results():
    spec = importlib.util.spec_from_file_location("performance_table",
                                                  os.path.join(ROOT, "benchmarks", "performance_table.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    with open(os.path.join(ROOT, "README.md")) as f:
        readme = f.read()
    assert mod.section() in readme
    assert mod.precision_section() in readme
