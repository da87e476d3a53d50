from pathlib import Path

import pytest


@pytest.fixture
def unrendered_figures(monkeypatch):
    """Figures drawn but not rasterised: ``savefig`` writes a PNG signature only. For tests
    of what a report says and which figures it writes; the tests of how the figures look
    (test_fig3_..., test_figure_readability, test_report_numbers_...) render for real."""
    import matplotlib.figure

    def save(self, fname, *args, **kwargs):
        if hasattr(fname, "write"):  # a figure drawn into bytes (engine.results)
            fname.write(b"\x89PNG\r\n\x1a\n")
        else:
            Path(fname).write_bytes(b"\x89PNG\r\n\x1a\n")

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", save)
