"""The GPU path of the networks without a GPU: provider choice, I/O binding, the keypoint stage's padded batches, the GPU benchmark."""

import importlib.util
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest

from fishnb.detect import topdown
from fishnb.detect.model import default_providers, on_gpu, run_session

ROOT = Path(__file__).resolve().parents[1]


class FakeSession:
    """What fishnb asks of an onnxruntime session, recording the calls; its outputs echo the input's batch."""

    def __init__(self, providers, outputs=("out",)):
        self.providers, self.output_names, self.calls = providers, outputs, []

    def get_providers(self):
        return list(self.providers)

    def get_session_options(self):
        return type("Options", (), {"intra_op_num_threads": 0})()  # onnxruntime's default: all cores

    def get_outputs(self):
        return [type("Output", (), {"name": name})() for name in self.output_names]

    def run(self, names, feeds):
        self.calls.append(("run", {name: array.shape for name, array in feeds.items()}))
        return self._outputs(next(iter(feeds.values())))

    def _outputs(self, array):
        return [np.full((len(array), 2), float(k)) for k, _ in enumerate(self.output_names)]

    def io_binding(self):
        session = self

        class Binding:
            def bind_cpu_input(self, name, array):
                session.calls.append(("input", name, array.shape))
                self.array = array

            def bind_output(self, name):
                session.calls.append(("output", name))

            def copy_outputs_to_cpu(self):
                session.calls.append(("copy",))
                return session._outputs(self.array)

        return Binding()

    def run_with_iobinding(self, binding):
        self.calls.append(("run_with_iobinding",))


@pytest.mark.parametrize("available, expected", [
    (["CPUExecutionProvider"], ["CPUExecutionProvider"]),
    (["TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"], ["CUDAExecutionProvider", "CPUExecutionProvider"]),
])
def test_a_cuda_provider_is_chosen_when_onnxruntime_gpu_offers_it(monkeypatch, available, expected):
    monkeypatch.setattr(ort, "get_available_providers", lambda: available)
    assert default_providers() == expected


def test_the_cpu_runs_the_session_plainly():
    session = FakeSession(["CPUExecutionProvider"])
    outputs = run_session(session, {"images": np.zeros((2, 3, 4, 4), np.float32)})
    assert not on_gpu(session) and session.calls == [("run", {"images": (2, 3, 4, 4)})] and outputs[0].shape == (2, 2)


def test_a_gpu_session_goes_through_io_binding_once_per_input_and_output():
    session = FakeSession(["CUDAExecutionProvider", "CPUExecutionProvider"], outputs=("boxes", "scores"))
    outputs = run_session(session, {"images": np.zeros((2, 3, 4, 4), np.float32)})
    assert on_gpu(session)
    assert session.calls == [("input", "images", (2, 3, 4, 4)), ("output", "boxes"), ("output", "scores"), ("run_with_iobinding",), ("copy",)]
    assert [o[0, 0] for o in outputs] == [0.0, 1.0]


@pytest.mark.parametrize("providers, n, fed", [(["CUDAExecutionProvider"], 5, 16), (["CUDAExecutionProvider"], 32, 32), (["CPUExecutionProvider"], 5, 5)])
def test_the_keypoint_stage_pads_its_crops_on_a_gpu_only(providers, n, fed):
    session = FakeSession(providers, outputs=("keypoints", "log_scale", "visible", "quality"))
    model = topdown.KeypointModel(session, Path("fake.onnx"), "crops", topdown.CROP_SIZE, topdown.MARGIN)
    output = topdown.run_keypoint_model(model, np.ones((n, 3, 8, 8), np.float32))
    assert all(len(part) == n for part in output)
    fed_shapes = [call[-1] for call in session.calls if call[0] == "input"] or [call[1]["crops"] for call in session.calls if call[0] == "run"]
    assert fed_shapes == [(fed, 3, 8, 8)]


def _gpu_benchmark():
    spec = importlib.util.spec_from_file_location("gpu_benchmark", ROOT / "benchmarks" / "gpu.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_gpu_benchmark_on_a_cpu_says_so_and_writes_no_gpu_key(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(ort, "get_available_providers", lambda: ["CPUExecutionProvider"])
    out = tmp_path / "gpu.json"
    assert _gpu_benchmark().main(["--json", str(out), "--pairs", str(ROOT / "data" / "sample" / "noBG"), "--cpu-pairs", "1"]) == 0
    printed = capsys.readouterr().out
    assert "CPU provider:" in printed and "no CUDA execution provider" in printed
    assert not out.exists()


@pytest.mark.filterwarnings("ignore:Specified provider 'CUDAExecutionProvider' is not in available provider names")
def test_the_gpu_benchmark_refuses_a_cuda_provider_that_did_not_start(tmp_path, capsys, monkeypatch):
    """onnxruntime falls back to the CPU when CUDA's libraries are missing: no gpu_ figure may come from that."""
    module = _gpu_benchmark()
    monkeypatch.setattr(ort, "get_available_providers", lambda: ["CUDAExecutionProvider", "CPUExecutionProvider"])
    monkeypatch.setattr(ort, "preload_dlls", lambda: None, raising=False)
    monkeypatch.setattr(module, "pipeline_rate", lambda *args, **options: (1.0, module.StageTimer(), 1))
    out = tmp_path / "gpu.json"
    assert module.main(["--json", str(out), "--pairs", str(ROOT / "data" / "sample" / "noBG")]) == 1
    assert "did not start" in capsys.readouterr().out and not out.exists()
