"""The console entry points' shared ending: a user error is one stderr line and status 2, a bug stays a traceback."""
from __future__ import annotations

import pytest

from gdm_ros.cli.common import USER_ERROR, console_main
from gdm_ros.errors import DataFormatError, GdmError


def test_user_error_becomes_one_line_and_status_2(tmp_path, capsys):
    @console_main('gdm_tool')
    def main(argv: list[str] | None = None) -> int:
        raise DataFormatError(tmp_path / 'poses.txt', 'expected 12 numbers, got 3', line=4)

    assert main([]) == USER_ERROR == 2
    out, err = capsys.readouterr()
    assert out == ''
    assert err.startswith('error: gdm_tool: ') and err.count('\n') == 1
    assert 'poses.txt' in err and 'expected 12 numbers, got 3' in err


def test_status_and_arguments_pass_through(capsys):
    @console_main('gdm_tool')
    def main(argv: list[str] | None = None) -> int:
        """Docstring kept."""
        return len(argv or [])

    assert main(['a', 'b', 'c']) == 3 and main() == 0
    assert main.__doc__ == 'Docstring kept.' and main.__name__ == 'main'
    assert capsys.readouterr().err == ''


def test_other_exceptions_are_not_swallowed():
    @console_main('gdm_tool')
    def main() -> int:
        raise ValueError('a bug, not a user error')

    with pytest.raises(ValueError, match='a bug'):
        main()


def test_every_subclass_of_gdm_error_counts(capsys):
    class Custom(GdmError):
        pass

    @console_main('replay')
    def main() -> int:
        raise Custom('bag is missing')

    assert main() == 2
    assert capsys.readouterr().err == 'error: replay: bag is missing\n'
