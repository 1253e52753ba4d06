"""flowkit.devices.resolve_device: the one rule that picks a torch device."""

import pytest
import torch

from flowkit.devices import DEVICE_HELP, device_name, device_option, resolve_device
from flowkit.train import TrainConfig, Trainer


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


@pytest.mark.parametrize("name, canonical", [(None, "auto"), (" Auto ", "auto"), ("CPU", "cpu"), ("cuda:1", "cuda:1")])
def test_device_name_checks_the_form_without_asking_the_hardware(name, canonical):
    assert device_name(name) == canonical


def test_train_config_takes_every_device_name_and_refuses_a_typo():
    assert TrainConfig(device="cuda:1").device == "cuda:1"  # the form is valid; the trainer asks the hardware
    assert TrainConfig(device="CPU").device == "cpu"
    with pytest.raises(ValueError, match=r"device 'tpu' is unknown; use 'auto', 'cpu', 'cuda', 'cuda:N'"):
        TrainConfig(device="tpu")


@pytest.mark.skipif(torch.cuda.device_count() > 3, reason="needs a machine with at most 3 GPUs")
def test_the_trainer_refuses_a_gpu_this_machine_lacks():
    cfg = TrainConfig(max_steps=1, device="cuda:3", progress=False, tensorboard=False)
    with pytest.raises(ValueError, match=r"device 'cuda:3' is not available"):
        Trainer(torch.nn.Linear(2, 2), lambda model, batch, generator: model(batch.x1).sum(), [torch.zeros(4, 2)], cfg)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_the_trainer_puts_the_model_on_the_asked_gpu():
    last = torch.cuda.device_count() - 1
    cfg = TrainConfig(max_steps=1, device=f"cuda:{last}", progress=False, tensorboard=False)
    trainer = Trainer(
        torch.nn.Linear(2, 2), lambda model, batch, generator: model(batch.x1).sum(), [torch.zeros(4, 2)], cfg
    )
    assert trainer.device == torch.device("cuda", last)
    assert next(trainer.model.parameters()).device == torch.device("cuda", last)


def test_every_command_documents_the_same_device_names():
    import argparse

    from flowkit_motion.ablation.runner import parser as ablation_parser
    from flowkit_motion.cli import build_parser as motion_parser

    helps = []
    for parser in (motion_parser(), ablation_parser()):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub in action.choices.values():
                    helps += [a.help for a in sub._actions if "--device" in a.option_strings]
            elif "--device" in action.option_strings:
                helps.append(action.help)
    assert len(helps) >= 4  # sample, serve, train, the ablation
    assert all(DEVICE_HELP in h for h in helps), helps
