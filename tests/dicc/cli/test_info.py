"""`dicc info`: the parameter table per model and part."""

import subprocess
import sys

from dicc.cli import main
from dicc.models.registry import list_models


def test_info_lists_every_model_and_part(capsys):
    assert main(["info"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0].split() == ["model", "part", "parameters", "paper", "vs", "paper"]
    # Compared by cells: the columns are as wide as their widest entry (38.00M of DispNetC).
    cells = [line.split() for line in lines]
    assert ["dicc", "total", "1,407,330", "1.70M", "-17.2%"] in cells
    assert ["dicc-unet", "total", "1,668,402", "1.70M", "-1.9%"] in cells
    assert ["dispnetc", "total", "2,706,118", "38.00M", "-92.9%"] in cells
    assert any(line.split()[:3] == ["matching", "3,785,281", "3.84M"] for line in lines)
    for name in ("dicc-norefine", "dicc-refine", "dicc-warp", "ssd", "regression"):
        assert any(line.startswith(name + " ") for line in lines), name


def test_info_markdown_for_some_models(capsys):
    assert main(["info", "--markdown", "baseline3d"]) == 0
    assert capsys.readouterr().out.splitlines() == [
        "| model | part | parameters | paper | vs paper |",
        "|---|---|---:|---:|---:|",
        "| baseline3d | total | 4,216,065 | 4.26M | -1.0% |",
        "|  | feature | 430,784 |  |  |",
        "|  | matching | 3,785,281 | 3.84M | -1.4% |",
        "",
        "| model | architecture | range (px) | input multiple | min side (px) | outputs | "
        "gradients | matching cost | runs on |",
        "|---|---|---:|---:|---:|---|---|---|---|",
        "| baseline3d | baseline3d | 192 | 48 | 48 | disp, cost, entropy (over 64) | yes | "
        "exposed | any device |",
    ]


def test_info_names_the_architecture_a_shipped_name_or_its_tag_loads(capsys):
    # dicc-rds is the U-Net DICC: counted against the paper's DICC, its tag beside it.
    assert main(["info", "--markdown", "dicc-rds", "dicc-lite.mix"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "| dicc-rds | total | 1,668,402 | 1.70M | -1.9% |" in lines
    assert any(line.startswith("| dicc-rds | dicc-unet (dicc-unet.rds) | 66 |") for line in lines)
    assert any(line.startswith("| dicc-lite.mix | dicc-lite (dicc-lite.mix) | 66 |")
               for line in lines)


def test_info_usage_errors_exit_2_with_one_line():
    result = subprocess.run(
        [sys.executable, "-m", "dicc", "info", "nosuchnet"], capture_output=True, text=True
    )
    assert result.returncode == 2
    (line,) = result.stderr.strip().splitlines()
    # The names --model takes, registry ones among them.
    assert line.startswith("dicc info: error: unknown model 'nosuchnet': not a shipped name or tag")
    assert f"registry name ({', '.join(list_models())})" in line


CONV_NET = '''
import torch
from torch import nn

class Net(nn.Module):
    max_disp = 16

    def __init__(self):
        super().__init__()
        self.conv = nn.Conv2d(6, 8, 3, padding=1)

    def forward(self, left, right):
        return self.conv(torch.cat([left, right], 1)).mean(1)

def make():
    return Net()
'''


def test_info_counts_the_gflops_of_one_forward_at_384x1280(install_module, capsys):
    # One 3x3 conv of 6 to 8 channels at 384x1280: 2 x 6 x 8 x 9 multiply-adds a pixel;
    # SSD's shifts and differences are elementwise work, which the count leaves out.
    install_module("conv_net_info", CONV_NET)
    assert main(["info", "--markdown", "--gflops", "conv_net_info:make", "ssd"]) == 0
    lines = capsys.readouterr().out.splitlines()
    table = lines[lines.index("| model | range (px) | GFLOPs 384x1280 |"):]
    assert table[2] == f"| conv_net_info:make | 16 | {2 * 6 * 8 * 9 * 384 * 1280 / 1e9:,.2f} |"
    assert table[3] == "| ssd | 192 | 0 (no torch work to count) |"


def test_info_gflops_counts_named_models_only(capsys):
    assert main(["info", "--gflops"]) == 2  # every registry model at 384x1280: name them
    assert "dicc info MODEL... --gflops" in capsys.readouterr().err


def test_info_of_an_onnx_graph_counts_no_parameters_nor_gflops(stand_in_graph, tmp_path,
                                                                 monkeypatch, capsys):
    # An ONNX graph runs no torch operators and holds no torch parameters: its size is not a
    # zero to print, and its GFLOPs say why they are not counted.
    import onnx

    monkeypatch.chdir(tmp_path)
    onnx.save(stand_in_graph(("disp",)), "stand_in.onnx")
    assert main(["info", "--markdown", "--gflops", "--max-disp", "16", "stand_in.onnx"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("no parameters to count: the models named hold no torch modules\n")
    assert "| stand_in.onnx | 16 | not counted: it runs no torch operators (an ONNX graph) |" in out
