"""progress.progress_bar: a bar on a terminal or on request, a silent NullBar otherwise."""

import io

import pytest

from pilotdyn.progress import NullBar, progress_bar


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def _use(bar):
    """Every call pilotdyn's modules make on a bar."""
    bar.update(2)
    bar.n = 3.0
    bar.refresh()


def test_not_a_terminal_writes_nothing(monkeypatch):
    err = io.StringIO()
    monkeypatch.setattr("sys.stderr", err)
    for enabled in (None, False):
        with progress_bar(10.0, enabled) as bar:
            assert isinstance(bar, NullBar)
            _use(bar)
    assert err.getvalue() == ""


def test_terminal_or_request_shows_the_bar_and_closes_it(monkeypatch):
    for stream, enabled in ((_Terminal(), None), (io.StringIO(), True)):
        monkeypatch.setattr("sys.stderr", stream)
        with progress_bar(10.0, enabled, desc="reconstruct") as bar:
            assert not isinstance(bar, NullBar)
            _use(bar)
        assert "reconstruct" in stream.getvalue() and "3.0/10.0 s" in stream.getvalue()
        assert bar.disable            # tqdm marks a closed bar disabled


def test_closed_when_the_work_raises(monkeypatch):
    monkeypatch.setattr("sys.stderr", io.StringIO())
    with pytest.raises(RuntimeError):
        with progress_bar(5, True, unit="draw") as bar:
            bar.update(1)
            raise RuntimeError("failed draw")
    assert bar.disable
