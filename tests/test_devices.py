"""flowkit.devices.resolve_device: the one rule that picks a torch device."""

import pytest
import torch

from flowkit.devices import device_option, resolve_device


def test_auto_and_none_pick_cuda_only_when_torch_sees_one():
    expected = "cuda" if torch.cuda.is_available() else "cpu"
    assert resolve_device(None).type == expected and resolve_device("auto").type == expected
    assert resolve_device(" CPU ") == torch.device("cpu") and resolve_device(torch.device("cpu")).type == "cpu"


@pytest.mark.parametrize("name", ["gpu", "cuda:x", "tpu", ""])
def test_an_unknown_name_is_a_one_line_value_error(name):
    with pytest.raises(ValueError, match=r"^device .* is unknown; use 'auto', 'cpu'") as info:
        resolve_device(name)
    assert "\n" not in str(info.value)


def test_a_device_this_machine_lacks_is_refused_by_name():
    with pytest.raises(ValueError, match=r"device 'cuda:99' is not available"):
        resolve_device("cuda:99")
    with pytest.raises(ValueError, match="not available"):
        device_option("cuda:99")
    assert device_option("auto") == "auto" and device_option(None) is None


def test_commands_report_a_bad_device_in_one_line(tmp_path, capsys):
    from flowkit_motion.cli import main

    run = tmp_path / "missing-run"
    assert main(["sample", "--run", str(run), "--device", "gpu", "--n", "1", "--out", str(tmp_path / "s.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "error: device 'gpu' is unknown" in err
