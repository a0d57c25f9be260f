"""One error convention for every command-line tool (``pwl_identifier.errors``): bad input is
one line and exit 2, an internal error one line and exit 1 (the traceback with ``--debug`` or
``PWL_DEBUG=1``), an interrupt 130."""
import importlib

import pytest

from pwl_identifier.errors import ArgumentParser, InputError, run_cli


class _Bad(Exception):
    pass


def _raise(exc):
    def body(argv):
        raise exc
    return body


def test_input_error_is_one_line_and_exit_2(capsys):
    assert run_cli('tool', _raise(InputError("'x' must be > 0")), []) == 2
    assert capsys.readouterr().err == "tool: 'x' must be > 0\n"
    assert run_cli('tool', _raise(_Bad('no such bag')), [], input_errors=(_Bad,)) == 2
    assert capsys.readouterr().err == 'tool: no such bag\n'


def test_internal_error_is_one_line_and_exit_1(capsys, monkeypatch):
    monkeypatch.delenv('PWL_DEBUG', raising=False)
    assert run_cli('tool', _raise(ZeroDivisionError('division by zero')), []) == 1
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'Traceback' not in err
    assert err.startswith('tool: internal error: ZeroDivisionError: division by zero')


@pytest.mark.parametrize('how', ['--debug', 'env'])
def test_the_traceback_on_request(how, capsys, monkeypatch):
    seen = []

    def body(argv):
        seen.append(list(argv))
        raise ZeroDivisionError('division by zero')

    monkeypatch.delenv('PWL_DEBUG', raising=False)
    if how == 'env':
        monkeypatch.setenv('PWL_DEBUG', '1')
    argv = ['a', '--debug', 'b'] if how == '--debug' else ['a', 'b']
    assert run_cli('tool', body, argv) == 1
    assert seen == [['a', 'b']]          # --debug is the convention's, not the tool's
    err = capsys.readouterr().err
    assert 'Traceback' in err and 'in body' in err
    assert err.rstrip().splitlines()[-1].startswith('tool: internal error: ZeroDivisionError')


def test_interrupt_is_130_and_the_status_passes_through():
    assert run_cli('tool', _raise(KeyboardInterrupt()), []) == 130
    assert run_cli('tool', lambda argv: 7, []) == 7


def test_usage_error_is_one_line_and_help_lists_debug(capsys):
    p = ArgumentParser(prog='tool')
    p.add_argument('--n', type=int)
    with pytest.raises(SystemExit) as e:
        p.parse_args(['--n', 'x'])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and err.startswith('tool: argument --n')
    assert '--debug' in p.format_help()


@pytest.mark.parametrize('module, prog, body', [
    ('pwl_identifier.cli.identify', 'pwl_identify', 'run'),
    ('pwl_identifier.cli.fleet', 'pwl_fleet', 'run'),
    ('pwl_sim.cli', 'pwl_simulate', 'run'),
    ('pwl_identifier.cli.bag', 'pwl_bag info', '_main'),
    ('pwl_identifier.cli.demo', 'pwl_demo', '_main'),
])
def test_every_tool_follows_the_convention(module, prog, body, capsys, monkeypatch):
    mod = importlib.import_module(module)
    monkeypatch.delenv('PWL_DEBUG', raising=False)
    monkeypatch.setattr(mod, body, lambda *a, **k: {}['missing'])
    assert mod.main(['info', 'x.mcap'] if 'bag' in module else []) == 1
    err = capsys.readouterr().err
    assert err == f"{prog}: internal error: KeyError: 'missing' (--debug or PWL_DEBUG=1 " \
                  'shows the traceback)\n'
