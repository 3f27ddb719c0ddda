import functools
import gzip
import http.server
import shutil
import threading

import numpy as np
import pytest
from PIL import Image

from cgen_jax.data import DataError, download_mnist, load_celeba, load_mnist, read_attributes


def _idx_images(n, rows=28, cols=28, magic=2051):
    header = b"".join(v.to_bytes(4, "big") for v in (magic, n, rows, cols))
    return header + np.random.default_rng(0).integers(0, 255, n * rows * cols, np.uint8).tobytes()


def _idx_labels(n, magic=2049):
    return magic.to_bytes(4, "big") + n.to_bytes(4, "big") + (np.arange(n) % 10).astype(
        np.uint8).tobytes()


def _write_t10k(folder, images: bytes, labels: bytes, gz=True):
    folder.mkdir(parents=True, exist_ok=True)
    for name, data in (("t10k-images-idx3-ubyte", images), ("t10k-labels-idx1-ubyte", labels)):
        if gz:
            (folder / (name + ".gz")).write_bytes(gzip.compress(data))
        else:
            (folder / name).write_bytes(data)


def test_real_mnist_t10k_seeded_split(mnist_dir):
    d = load_mnist(mnist_dir)
    assert d.split == "t10k-seeded"
    assert d.train_x.shape == (8000, 28, 28, 1) and d.val_x.shape == (2000, 28, 28, 1)
    assert d.train_x.dtype == np.float32 and 0.0 <= d.train_x.min() and d.train_x.max() <= 1.0
    counts = np.bincount(np.concatenate([d.train_y, d.val_y]), minlength=10)
    assert counts[0] == 980 and counts[8] == 974  # the documented test-split counts
    again = load_mnist(mnist_dir)
    np.testing.assert_array_equal(d.val_y, again.val_y)  # the split is seeded
    other = load_mnist(mnist_dir, seed=1)
    assert not np.array_equal(d.val_y, other.val_y)


def test_raw_and_gzip_files_read_alike(tmp_path):
    imgs, labs = _idx_images(20), _idx_labels(20)
    _write_t10k(tmp_path / "gz", imgs, labs, gz=True)
    _write_t10k(tmp_path / "raw", imgs, labs, gz=False)
    a, b = load_mnist(tmp_path / "gz"), load_mnist(tmp_path / "raw")
    np.testing.assert_array_equal(a.train_x, b.train_x)


def test_missing_folder(tmp_path):
    with pytest.raises(DataError, match="does not exist; pass --data-dir"):
        load_mnist(tmp_path / "nope")


def test_truncated_gzip(tmp_path):
    _write_t10k(tmp_path, _idx_images(20), _idx_labels(20))
    p = tmp_path / "t10k-images-idx3-ubyte.gz"
    p.write_bytes(p.read_bytes()[:200])
    with pytest.raises(DataError, match="truncated or not valid gzip"):
        load_mnist(tmp_path)


def test_wrong_magic(tmp_path):
    _write_t10k(tmp_path, _idx_images(20, magic=2049), _idx_labels(20))
    with pytest.raises(DataError, match="magic number 2049, expected 2051"):
        load_mnist(tmp_path)


def test_count_mismatch(tmp_path):
    _write_t10k(tmp_path, _idx_images(20), _idx_labels(19))
    with pytest.raises(DataError, match="20 images but 19 labels"):
        load_mnist(tmp_path)


def test_truncated_payload(tmp_path):
    _write_t10k(tmp_path, _idx_images(20)[:-100], _idx_labels(20))
    with pytest.raises(DataError, match="truncated or corrupt"):
        load_mnist(tmp_path)


@pytest.fixture
def loopback_server():
    """Serve a folder over http on 127.0.0.1 (a random free port)."""
    servers = []

    def serve(folder):
        handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(folder))
        handler.log_message = lambda *a, **k: None
        srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
        threading.Thread(target=srv.serve_forever, daemon=True).start()
        servers.append(srv)
        return f"http://127.0.0.1:{srv.server_address[1]}/"

    yield serve
    for s in servers:
        s.shutdown()
        s.server_close()


def test_download_verifies_checksums(mnist_dir, tmp_path, loopback_server):
    url = loopback_server(mnist_dir)
    dest = tmp_path / "dl"
    paths = download_mnist(dest, base_url=url, splits=("test",))
    assert sorted(p.name for p in paths) == ["t10k-images-idx3-ubyte.gz",
                                             "t10k-labels-idx1-ubyte.gz"]
    d = load_mnist(dest)
    assert len(d.train_x) + len(d.val_x) == 10000


def test_download_rejects_wrong_file(mnist_dir, tmp_path, loopback_server):
    served = tmp_path / "served"
    served.mkdir()
    shutil.copy(mnist_dir / "t10k-labels-idx1-ubyte.gz", served)
    # A valid IDX image file that is not MNIST's: the checksum must catch it.
    (served / "t10k-images-idx3-ubyte.gz").write_bytes(gzip.compress(_idx_images(10000)))
    dest = tmp_path / "dl"
    with pytest.raises(DataError, match="checksum mismatch"):
        download_mnist(dest, base_url=loopback_server(served), splits=("test",))
    assert not (dest / "t10k-images-idx3-ubyte.gz").exists()
    assert not any(p.name.endswith(".part") for p in dest.iterdir())  # nothing half-written


def test_download_unreachable(tmp_path, loopback_server):
    url = loopback_server(tmp_path / "empty_dir_that_serves_404s")
    with pytest.raises(DataError, match="could not download"):
        download_mnist(tmp_path / "dl", base_url=url, splits=("test",))


def test_load_with_download_through_env(mnist_dir, tmp_path, loopback_server, monkeypatch):
    served = tmp_path / "served"
    served.mkdir()
    for f in mnist_dir.glob("*.gz"):
        shutil.copy(f, served)
    monkeypatch.setenv("CGEN_DATA_DIR", str(tmp_path / "root"))
    url = loopback_server(served)
    with pytest.raises(DataError, match="could not download"):
        # The full set is requested by default; the served folder lacks the 60k train images.
        load_mnist(download=True, base_url=url)
    download_mnist(tmp_path / "root" / "mnist", base_url=url, splits=("test",))
    assert load_mnist().folder == str(tmp_path / "root" / "mnist")


# ------------------------------------------------------------------------------------ CelebA


def test_real_celeba_subset(celeba_dir):
    attrs = read_attributes(celeba_dir)
    assert len(attrs.files) == 5286 and len(attrs.names) == 40
    eg = attrs.values[:, attrs.names.index("Eyeglasses")] > 0
    assert eg.sum() == 287
    d = load_celeba(celeba_dir, attribute="Eyeglasses", progress=False)
    assert d.train_x.shape == (4021, 64, 64, 3) and d.train_x.dtype == np.float32
    assert (d.train_y.sum(), d.val_y.sum(), d.test_y.sum()) == (241, 24, 22)
    assert 0.0 <= d.train_x.min() and d.train_x.max() <= 1.0
    s = load_celeba(celeba_dir, attribute="Smiling", progress=False)  # from the cache
    np.testing.assert_array_equal(s.train_x, d.train_x)
    assert s.train_y.sum() + s.val_y.sum() + s.test_y.sum() == 2393


def _fake_celeba(folder, n=4, drop_image=None, bad_count=False):
    (folder / "img_align_celeba").mkdir(parents=True)
    names = [f"{i:06d}.jpg" for i in range(1, n + 1)]
    for i, f in enumerate(names):
        if f != drop_image:
            arr = np.full((218, 178, 3), 40 * i, np.uint8)
            Image.fromarray(arr).save(folder / "img_align_celeba" / f)
    attrs = ["Eyeglasses", "Smiling"]
    rows = [f"{f} {1 if i % 2 else -1} -1" for i, f in enumerate(names)]
    (folder / "list_attr_celeba.txt").write_text(
        "\r\n".join([str(n + (1 if bad_count else 0)), " ".join(attrs) + " "] + rows) + "\r\n")
    (folder / "list_eval_partition.txt").write_text(
        "\r\n".join(f"{f} {i % 3}" for i, f in enumerate(names)) + "\r\n")


def test_celeba_centre_crop_and_size(tmp_path):
    _fake_celeba(tmp_path)
    d = load_celeba(tmp_path, attribute="Eyeglasses", image_size=32, cache=False,
                    progress=False)
    assert d.train_x.shape[1:] == (32, 32, 3)
    assert d.train_y.tolist() == [0, 1]  # files 1 and 4 (partition 0), attribute -1 / 1


@pytest.mark.parametrize("case,match", [
    ("missing_dir", "does not exist"),
    ("unknown_attr", "unknown CelebA attribute 'Glasses'"),
    ("missing_image", "is listed in list_attr_celeba.txt but missing"),
    ("bad_count", "header says 5 images but 4 rows"),
])
def test_celeba_errors(tmp_path, case, match):
    folder = tmp_path / "c"
    if case != "missing_dir":
        _fake_celeba(folder, drop_image="000002.jpg" if case == "missing_image" else None,
                     bad_count=case == "bad_count")
    with pytest.raises(DataError, match=match):
        load_celeba(folder, attribute="Glasses" if case == "unknown_attr" else "Smiling",
                    cache=False, progress=False)


def test_written_json_reads_back_the_same_and_is_compact(tmp_path):
    import json

    from cgen_jax.io import columns, dumps, write_json

    obj = {"a": 1, "b": {"c": [1.5, None, {"d": np.float32(0.25)}], "e": {"f": np.arange(3)}},
           3: "x", "nan": float("nan"), "nested": {"x": {"y": {"z": [True, "s"]}}}}
    path = write_json(tmp_path / "r.json", obj)
    back = json.loads(path.read_text())
    want = json.loads(json.dumps(obj, default=lambda o: np.asarray(o).tolist()))
    assert json.dumps(back, sort_keys=True) == json.dumps(want, sort_keys=True)
    lines = path.read_text().splitlines()
    assert lines[0] == "{" and ' "a": 1,' in lines and '  "e": {"f":[0,1,2]}' in lines
    assert len(dumps(want)) < len(json.dumps(want, indent=2)) * 0.8
    assert json.loads(dumps({"x": 0.123456789, "y": [1e-12 / 3]})) == {"x": 0.1234568,
                                                                      "y": [3.333333e-13]}
    rows = [{"t": 1.0, "n": 2, "ci": [0, 1], "e": {"k": 1}}, {"t": 2.0, "n": 3, "ci": [1, 2],
                                                             "e": {"k": 2}}]
    assert columns(rows) == {"t": [1.0, 2.0], "n": [2, 3], "ci": [[0, 1], [1, 2]],
                             "e": [{"k": 1}, {"k": 2}]}  # one level: dicts stay rows
    assert columns([]) == [] and columns([{"a": 1}, {"b": 1}]) == [{"a": 1}, {"b": 1}]


def test_a_written_figure_is_a_256_colour_png_of_the_same_picture(tmp_path):
    import io

    from matplotlib.figure import Figure

    from cgen_jax.io import write_figure

    fig = Figure(figsize=(3, 2))
    ax = fig.add_subplot()
    ax.imshow(np.random.default_rng(0).random((16, 16, 3)))
    ax.plot([0, 15], [0, 15], "r-")
    path = write_figure(fig, tmp_path / "f.png")
    image = Image.open(path)
    assert image.format == "PNG" and image.mode == "P" and len(image.getpalette()) <= 3 * 256
    raw = io.BytesIO()
    fig.savefig(raw, format="png", dpi=110, bbox_inches="tight")
    full = np.asarray(Image.open(raw).convert("RGB"), np.float32)
    assert full.shape == np.asarray(image.convert("RGB")).shape
    assert np.abs(full - np.asarray(image.convert("RGB"), np.float32)).mean() < 4.0  # of 255
    assert path.stat().st_size < raw.getbuffer().nbytes


def test_a_config_read_back_from_its_json_is_the_same_config():
    """A float finer than the written precision still matches once read back (``same_config``
    compares with ``io.as_written``), so finished runs and checkpoints are found again."""
    import dataclasses
    import json

    from cgen_jax.io import dumps
    from cgen_jax.pipelines import classification
    from cgen_jax.pipelines.common import same_config

    cfg = classification.get_config("mnist", "tiny", alpha=0.123456789)
    saved = json.loads(dumps(dataclasses.asdict(cfg)))
    assert saved["alpha"] == 0.1234568 and same_config(saved, cfg)
    assert not same_config({**saved, "alpha": 0.5}, cfg)
