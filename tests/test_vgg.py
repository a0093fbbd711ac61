"""Loading a local torchvision-format VGG-16 state dict into the baseline."""

import pytest
import torch
import torchvision

from fashionnet import FashionNet
from fashionnet.vgg import load_vgg16_state_dict


@pytest.fixture(scope="module")
def vgg_file(tmp_path_factory):
    torch.manual_seed(0)
    state = torchvision.models.vgg16(weights=None).state_dict()
    path = tmp_path_factory.mktemp("vgg") / "vgg16.pth"
    torch.save(state, path)
    return path, state


def test_loads_into_the_baseline(vgg_file):
    path, state = vgg_file
    model = FashionNet(rotation_invariant=False, num_attributes=10)
    keys = load_vgg16_state_dict(model, path)
    assert len(keys) == 26
    first = model.encoder[0][0]
    torch.testing.assert_close(first.weight, state["features.0.weight"])
    last = [m for m in model.conv5.modules() if isinstance(m, torch.nn.Conv2d)][-1]
    torch.testing.assert_close(last.bias, state["features.28.bias"])


def test_width_mismatch_names_file_and_key(vgg_file):
    path, _ = vgg_file
    model = FashionNet(rotation_invariant=False, width=0.5, input_size=64, num_attributes=10)
    with pytest.raises(ValueError, match=r"vgg16\.pth.*'features\.0\.weight'"):
        load_vgg16_state_dict(model, path)


def test_rotation_invariant_and_batch_norm_models_are_refused(vgg_file):
    path, _ = vgg_file
    small = {"width": 0.125, "input_size": 32, "num_attributes": 10}
    with pytest.raises(ValueError, match="rotation_invariant=False"):
        load_vgg16_state_dict(FashionNet(**small), path)
    with pytest.raises(ValueError, match="batch_norm"):
        load_vgg16_state_dict(FashionNet(rotation_invariant=False, batch_norm=True, **small), path)


def test_other_files_are_refused(tmp_path):
    model = FashionNet(rotation_invariant=False, width=0.125, input_size=32, num_attributes=10)
    resnet = tmp_path / "resnet.pth"
    torch.save({"conv1.weight": torch.zeros(64, 3, 7, 7)}, resnet)
    with pytest.raises(ValueError, match=r"resnet\.pth.*'features\.0\.weight' is missing"):
        load_vgg16_state_dict(model, resnet)
    with pytest.raises(ValueError, match="not found"):
        load_vgg16_state_dict(model, tmp_path / "absent.pth")
    garbage = tmp_path / "garbage.pth"
    garbage.write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="garbage.pth"):
        load_vgg16_state_dict(model, garbage)
    with pytest.raises(TypeError, match="FashionNet"):
        load_vgg16_state_dict(torch.nn.Linear(1, 1), resnet)
