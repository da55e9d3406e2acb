"""The paper's deployment, replicated for side-by-side timing (needs the ``baseline`` extra).

Paper Sec. II-D / ../shared/PAPER.md: TF/Keras models converted to TensorFlow Lite, one
interpreter per net, called in parallel from Python through ``concurrent.futures``: the 72
FEMs on the window, a Gaussian fit, N feature samples as ONE batch through each of the 48
CPMs, a fit of the outputs, K and D. Here the same architecture and sizes as jexo's
(bi-LSTM x2 -> flatten -> dense -> dense(1) tanh; CPM dense (128, 64, 32, 16) -> 1 tanh),
built in Keras 2 (``tf_keras``: its LSTM converts to TFLite's fused
UNIDIRECTIONAL_SEQUENCE_LSTM, as the paper's TF 2.13-2.15 models did; Keras 3 leaves a
WHILE loop per direction, ~20x slower) and also exported to ONNX (tf2onnx) for ONNX Runtime,
driven by the very same thread-pool loop.

Weights: head (0, 0) of jexo's random-weight controller is copied into the Keras models
(:func:`check_against_jexo` compares outputs); every one of the 72 (48) interpreters gets its
own copy of the model bytes, so the memory footprint is that of 72 (48) distinct models.
Speed does not depend on the weight values. Converted models are cached under
``$JEXO_CACHE_DIR/baseline`` (conversion takes tens of seconds).
"""

from __future__ import annotations

import concurrent.futures
import hashlib
import os
import pathlib
from collections.abc import Callable

import numpy as np

from jexo.bench import report
from jexo.bench.inputs import bench_inputs
from jexo.models.cpm import CPMConfig
from jexo.models.ensemble import ensemble_head
from jexo.names import CHANNELS, FEATURES, OUTPUTS, WINDOW_LENGTH

BASELINES = ("tflite", "onnxruntime")
MEMBERS = 6


def _keras():
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    os.environ.setdefault("TF_USE_LEGACY_KERAS", "1")
    import tf_keras

    return tf_keras


def build_fem(h: int, dense: int, fem_head: dict | None = None, batch_size: int | None = 1,
              noise_std: float | None = None):
    """Keras FEM of jexo's architecture, batch 1 (a fixed shape TFLite's LSTM fusion needs).

    ``batch_size=None`` and ``noise_std`` (the paper's GaussianNoise, active in training
    only) give the training model (``benchmarks/train_throughput.py``).
    """
    keras = _keras()
    layers = keras.layers
    inp = keras.Input((WINDOW_LENGTH, len(CHANNELS)), batch_size=batch_size)
    x = inp if noise_std is None else layers.GaussianNoise(noise_std)(inp)
    x = layers.Bidirectional(layers.LSTM(h, return_sequences=True))(x)
    x = layers.Bidirectional(layers.LSTM(h, return_sequences=True))(x)
    x = layers.Flatten()(x)
    x = layers.Dense(dense, activation="relu")(x)
    model = keras.Model(inp, layers.Dense(1, activation="tanh")(x))
    if fem_head is not None:  # jexo's layout is Keras's (gates i, f, g, o; fwd then bwd)
        weights = []
        for name in ("lstm1", "lstm2"):
            p = {k: np.asarray(v) for k, v in fem_head[name].items()}
            for d in range(2):
                weights += [p["w_in"][d], p["w_rec"][d], p["b"][d]]
        for name in ("dense", "out"):
            weights += [np.asarray(fem_head[name]["w"]), np.asarray(fem_head[name]["b"])]
        model.set_weights(weights)
    return model


def build_cpm(cfg: CPMConfig, cpm_head: dict | None = None):
    """Keras CPM of jexo's architecture, any batch size."""
    keras = _keras()
    inp = keras.Input((len(FEATURES),))
    x = inp
    for width in cfg.widths:
        x = keras.layers.Dense(width, activation="relu")(x)
    model = keras.Model(inp, keras.layers.Dense(1, activation="tanh")(x))
    if cpm_head is not None:
        names = [f"dense_{i}" for i in range(len(cfg.widths))] + ["out"]
        model.set_weights([np.asarray(cpm_head[n][k]) for n in names for k in ("w", "b")])
    return model


def _cached(kind: str, key: str, make: Callable[[], bytes]) -> bytes:
    cache = pathlib.Path(os.environ.get("JEXO_CACHE_DIR", pathlib.Path.home() / ".cache/jexo"))
    path = cache / "baseline" / f"{kind}_{hashlib.sha256(key.encode()).hexdigest()[:16]}"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_bytes(make())
        os.replace(tmp, path)
    return path.read_bytes()


def _to_tflite(model) -> bytes:
    import tensorflow as tf

    return tf.lite.TFLiteConverter.from_keras_model(model).convert()


def _to_onnx(model) -> bytes:
    import tensorflow as tf
    import tf2onnx

    spec = [tf.TensorSpec(model.inputs[0].shape, tf.float32, name="x")]
    proto, _ = tf2onnx.convert.from_keras(model, input_signature=spec, opset=17)
    return proto.SerializeToString()


def _model_bytes(runtime: str, h: int, dense: int, cfg: CPMConfig, params) -> tuple[bytes, bytes]:
    import tensorflow as tf

    convert = _to_tflite if runtime == "tflite" else _to_onnx
    fem_head = ensemble_head(params.fem, 0, 0)
    cpm_head = ensemble_head(params.cpm, 0, 0)
    digest = hashlib.sha256(np.asarray(fem_head["dense"]["w"]).tobytes()).hexdigest()
    key = f"{runtime} {tf.__version__} h={h} dense={dense} cpm={cfg.widths} {digest}"
    fem = _cached(f"{runtime}_fem", key, lambda: convert(build_fem(h, dense, fem_head)))
    cpm = _cached(f"{runtime}_cpm", key, lambda: convert(build_cpm(cfg, cpm_head)))
    return fem, cpm


class _TFLiteNet:
    """One TFLite interpreter (one thread), its own copy of the model bytes."""

    def __init__(self, model: bytes, batch: int | None = None):
        import tensorflow as tf

        self._interp = tf.lite.Interpreter(model_content=bytes(bytearray(model)), num_threads=1)
        self._in = self._interp.get_input_details()[0]["index"]
        self._out = self._interp.get_output_details()[0]["index"]
        if batch is not None:
            self._interp.resize_tensor_input(self._in, [batch, len(FEATURES)])
        self._interp.allocate_tensors()

    def __call__(self, x: np.ndarray) -> np.ndarray:
        self._interp.set_tensor(self._in, x)
        self._interp.invoke()
        return self._interp.get_tensor(self._out)


class _OrtNet:
    """One ONNX Runtime session, single-threaded (the parallelism is the thread pool's)."""

    def __init__(self, model: bytes, batch: int | None = None):
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = 1
        self._session = ort.InferenceSession(model, options, providers=["CPUExecutionProvider"])
        self._name = self._session.get_inputs()[0].name

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self._session.run(None, {self._name: x})[0]


class PaperDeployment:
    """``step(window)`` of the paper's deployment: 72 + 48 nets through a thread pool."""

    def __init__(self, runtime: str, h: int = 32, n: int = 256, dense: int = 64,
                 cfg: CPMConfig | None = None, params=None, seed: int = 0):
        if runtime not in BASELINES:
            raise ValueError(f"baseline runtime must be one of {BASELINES}, got {runtime!r}")
        cfg = cfg or CPMConfig()
        params = params if params is not None else bench_inputs(h)[0]
        fem, cpm = _model_bytes(runtime, h, dense, cfg, params)
        net = _TFLiteNet if runtime == "tflite" else _OrtNet
        self.fems = [net(fem) for _ in range(MEMBERS * len(FEATURES))]
        self.cpms = [net(cpm, batch=n) for _ in range(MEMBERS * len(OUTPUTS))]
        self.n = n
        self.pool = concurrent.futures.ThreadPoolExecutor()  # the paper's concurrent.futures
        self.rng = np.random.default_rng(seed)
        self.k_s, self.d_s = np.asarray(params.k_s), np.asarray(params.d_s)
        self.sigma_max = np.asarray(params.sigma_max)

    def step(self, window: np.ndarray) -> tuple[np.ndarray, ...]:
        """Window (30, 15) -> (theta_d, dtheta_d, K, D), as the paper's inference process."""
        x = np.asarray(window, np.float32)[None]
        feats = np.array([f.result()[0, 0] for f in
                          [self.pool.submit(net, x) for net in self.fems]])
        feats = feats.reshape(MEMBERS, len(FEATURES))
        mu, sigma = feats.mean(0), feats.std(0)
        samples = self.rng.normal(mu, sigma, (self.n, len(FEATURES))).astype(np.float32)
        outs = np.stack([f.result()[:, 0] for f in
                         [self.pool.submit(net, samples) for net in self.cpms]])
        outs = outs.reshape(MEMBERS, len(OUTPUTS), self.n)
        mean, std = outs.mean((0, 2)), outs.std((0, 2))
        joints = len(self.k_s)
        k = self.k_s * np.clip(1 - std[:joints] / self.sigma_max[:joints], 0, 1)
        d = self.d_s * np.clip(1 - std[joints:] / self.sigma_max[joints:], 0, 1)
        return mean[:joints], mean[joints:], k, d

    def close(self) -> None:
        self.pool.shutdown()


def check_against_jexo(runtime: str, h: int = 32) -> tuple[float, float]:
    """Max |baseline - jexo| of head (0, 0) on a window and a feature batch (FEM, CPM)."""
    import jax
    import jax.numpy as jnp

    from jexo.models.cpm import cpm_apply
    from jexo.models.fem import fem_apply

    params, window, _, _ = bench_inputs(h)
    fem_bytes, cpm_bytes = _model_bytes(runtime, h, 64, CPMConfig(), params)
    net = _TFLiteNet if runtime == "tflite" else _OrtNet
    x = np.asarray(window, np.float32)[None]
    feats = np.random.default_rng(1).normal(0, 0.5, (8, len(FEATURES))).astype(np.float32)
    fem_ref = fem_apply(ensemble_head(params.fem, 0, 0), jnp.asarray(window))
    cpm_ref = jax.vmap(lambda f: cpm_apply(ensemble_head(params.cpm, 0, 0), f))(feats)
    fem_err = float(abs(net(fem_bytes)(x)[0, 0] - fem_ref))
    cpm_err = float(np.abs(net(cpm_bytes, batch=8)(feats)[:, 0] - np.asarray(cpm_ref)).max())
    return fem_err, cpm_err


def measure(runtime: str, h: int, n: int, timing) -> dict:
    """One latency row (``jexo.bench.report`` keys) for the replica with ``runtime``."""
    import time

    start = time.perf_counter()
    deployment = PaperDeployment(runtime, h=h, n=n)
    setup = time.perf_counter() - start
    window = np.asarray(bench_inputs(h)[1])
    for _ in range(max(timing.warmup, 1)):
        deployment.step(window)
    rounds = []
    for _ in range(timing.rounds):
        times = []
        for _ in range(timing.repeats):
            start = time.perf_counter()
            deployment.step(window)
            times.append(time.perf_counter() - start)
        rounds.append(times)
    deployment.close()
    return {"impl": runtime, "arch": "paper", "what": "step", "mode": "mc", "h": h, "n": n,
            "batch": 1,
            **report.summarize(rounds), "compile_s": setup}


def installed() -> list[str]:
    """The baseline runtimes whose packages are importable here."""
    from importlib.util import find_spec

    have = {name: find_spec(name) is not None
            for name in ("tensorflow", "tf_keras", "tf2onnx", "onnxruntime")}
    out = []
    if have["tensorflow"] and have["tf_keras"]:
        out.append("tflite")
        if have["tf2onnx"] and have["onnxruntime"]:
            out.append("onnxruntime")
    return out
