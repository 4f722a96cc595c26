"""Package files are found in a source tree and, through the override, anywhere."""
import os

from ndt2d_mapping import resources


def test_the_package_root_holds_the_package_files():
    root = resources.package_root()
    for folder in ("config/presets", "config/routes", "worlds", "urdf"):
        assert os.path.isdir(os.path.join(root, folder)), folder
    assert resources.package_path("config", "presets", "default.yaml") == os.path.join(root, "config", "presets",
                                                                                        "default.yaml")


def test_an_installed_package_is_found_by_its_share_folder(tmp_path, monkeypatch):
    share = tmp_path / "share" / "ndt2d_mapping"
    (share / "config").mkdir(parents=True)
    monkeypatch.setenv("NDT2D_MAPPING_ROOT", str(share))
    resources.package_root.cache_clear()
    try:
        assert resources.package_root() == str(share)
    finally:
        monkeypatch.delenv("NDT2D_MAPPING_ROOT")
        resources.package_root.cache_clear()
