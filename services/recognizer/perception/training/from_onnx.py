"""Turn a shipped YOLO11n ONNX export back into a trainable ultralytics `.pt`, to fine-tune it.

    teleop detector train --data runs/detector/synth_v2/data.yaml \\
        --model services/recognizer/perception/weights/sponge_yolo11n.onnx --lr0 0.0003 --warmup-epochs 0

Only the ONNX file is committed (the `.pt` it came from lived in a training folder), so to
continue from the shipped detector `train` rebuilds the model here: `yolo11n.yaml` with one class,
each convolution's weights from the export's initializers (named as ultralytics' modules are:
`model.0.conv.weight`, ...). The export fused every batch norm into its convolution
(y = W*x + b); an unfused Conv computes (W*x - mean) / sqrt(var + eps) * gamma + beta, so
setting mean = E[W*x], var = Var[W*x] - eps, gamma = sqrt(var + eps), beta = b + mean gives the
very same function in eval mode *and* batch statistics close to the running ones in train mode
(identity batch norms would have the first training step renormalise every layer). The moments
are measured on `calibration` images (the training split's) in one pass; the result is checked
against onnxruntime on them.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)


class FromOnnxError(ValueError):
    """An ONNX file that is not a one-class YOLO11n export of this project."""


def _initializers(path: Path) -> dict[str, np.ndarray]:
    import onnx
    from onnx import numpy_helper

    try:
        model = onnx.load(str(path))
    except Exception as exc:  # noqa: BLE001 - onnx raises several kinds for a bad file
        raise FromOnnxError(f"{path}: not an ONNX model ({exc})") from None
    return {i.name: numpy_helper.to_array(i).copy() for i in model.graph.initializer}


def onnx_to_pt(onnx_path: Path, out: Path, calibration: list[np.ndarray], imgsz: int = 320) -> Path:
    """Write `out` (.pt) holding the ONNX detector as a trainable DetectionModel; returns `out`.

    `calibration`: BGR images the batch-norm moments are measured on (a few dozen suffice).
    """
    import torch

    from services.recognizer.perception.detector.backends import OnnxYolo, letterbox
    from services.recognizer.perception.detector.offline import prepare_offline

    prepare_offline()
    from ultralytics.nn.modules import Conv
    from ultralytics.nn.tasks import DetectionModel

    onnx_path, out = Path(onnx_path), Path(out)
    weights = _initializers(onnx_path)
    model = DetectionModel("yolo11n.yaml", nc=1, verbose=False)
    state = model.state_dict()
    convs = {name: m for name, m in model.named_modules() if isinstance(m, Conv)}
    new: dict[str, torch.Tensor] = {}
    for name in convs:
        for part in ("weight", "bias"):
            key = f"{name}.conv.{part}"
            if key not in weights:
                raise FromOnnxError(f"{onnx_path}: no {key}: not a YOLO11n export of one class")
        new[f"{name}.conv.weight"] = torch.from_numpy(weights[f"{name}.conv.weight"])
    for key in state:
        if key in weights and key not in new:  # the head's plain convolutions, DFL
            new[key] = torch.from_numpy(weights[key])
    missing = [k for k in state if k not in new and ".bn." not in k]
    shapes = [k for k in new if tuple(new[k].shape) != tuple(state[k].shape)]
    if missing or shapes:
        raise FromOnnxError(
            f"{onnx_path}: does not fit yolo11n.yaml with one class "
            f"({len(missing)} tensors missing, {len(shapes)} of another shape, e.g. {(missing + shapes)[:2]})"
        )
    for name, m in convs.items():  # identity batch norms first: the function is the export's
        bias = torch.from_numpy(weights[f"{name}.conv.bias"])
        new[f"{name}.bn.weight"] = torch.ones_like(m.bn.weight)
        new[f"{name}.bn.bias"] = bias
        new[f"{name}.bn.running_mean"] = torch.zeros_like(m.bn.running_mean)
        new[f"{name}.bn.running_var"] = torch.full_like(m.bn.running_var, 1 - m.bn.eps)
    model.load_state_dict({**state, **new})
    model.eval()

    # moments of W*x per channel, measured with the (exact) identity-BN model
    sums: dict[str, list[torch.Tensor]] = {n: [] for n in convs}
    hooks = []
    for name, m in convs.items():

        def hook(_mod, _inp, output, name=name):
            z = output.detach().double()
            sums[name].append(torch.stack([z.mean((0, 2, 3)), (z * z).mean((0, 2, 3))]))

        hooks.append(m.conv.register_forward_hook(hook))
    detector = OnnxYolo(onnx_path)
    batch = []
    for img in calibration:
        padded, _, _ = letterbox(img, detector.shape)
        batch.append(torch.from_numpy(padded[..., ::-1].copy()).permute(2, 0, 1).float() / 255)
    if not batch:
        raise FromOnnxError("no calibration images")
    with torch.no_grad():
        for k in range(0, len(batch), 8):
            model(torch.stack(batch[k : k + 8]))
    for h in hooks:
        h.remove()
    fixed: dict[str, torch.Tensor] = {}
    for name, m in convs.items():
        moments = torch.stack(sums[name]).mean(0)
        mean, sq = moments[0], moments[1]
        var = torch.clamp(sq - mean * mean, min=1e-6).float()
        mean = mean.float()
        fixed[f"{name}.bn.running_mean"] = mean
        fixed[f"{name}.bn.running_var"] = var - m.bn.eps if bool((var > m.bn.eps).all()) else var
        fixed[f"{name}.bn.weight"] = torch.sqrt(fixed[f"{name}.bn.running_var"] + m.bn.eps)
        fixed[f"{name}.bn.bias"] = new[f"{name}.bn.bias"] + mean
    model.load_state_dict({**model.state_dict(), **fixed})
    model.names = {0: "sponge"}
    model.eval()

    # the rebuilt model must compute what the export does
    import onnxruntime as ort

    sess = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    x = torch.stack(batch[: min(4, len(batch))])
    with torch.no_grad():
        ours = model(x)[0].numpy()
    theirs = np.concatenate(
        [sess.run(None, {sess.get_inputs()[0].name: x[k : k + 1].numpy()})[0] for k in range(len(x))]
    )
    err = float(np.abs(ours - theirs).max() / max(float(np.abs(theirs).max()), 1e-6))
    if err > 1e-3:
        raise FromOnnxError(f"{onnx_path}: the rebuilt model differs from the export (relative {err:.2e})")
    log.info(
        "rebuilt %s as a trainable model (max relative difference %.1e on %d images)", onnx_path, err, len(x)
    )
    import datetime

    import ultralytics

    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(
        {
            "model": model,
            "train_args": {"imgsz": imgsz},
            "date": datetime.datetime.now().isoformat(),
            "version": ultralytics.__version__,
            "epoch": -1,
            "source_onnx": str(onnx_path.resolve()),
        },
        out,
    )
    return out
