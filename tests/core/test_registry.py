"""Registry: decorator registration, ConfigStore entries, loud duplicates, helpful unknown names."""

import dataclasses

import pytest
from hydra.core.config_store import ConfigStore

from multion.core.registry import Registry, RegistryError


@dataclasses.dataclass
class FooConfig:
    name: str = "foo_bar"
    size: int = 3


def make():
    reg = Registry("widget", group="test_widget")

    @reg.register("foo_bar", FooConfig)
    class FooBarWidget:
        def __init__(self, cfg):
            self.cfg = cfg

    return reg, FooBarWidget


def test_register_get_build_and_config_store():
    reg, cls = make()
    assert reg.get("foo_bar") is cls
    assert cls.registry_name == "foo_bar"
    assert "foo_bar" in reg and reg.names() == ["foo_bar"] and len(reg) == 1
    obj = reg.build("foo_bar", reg.make_config("foo_bar", {"size": 7}))
    assert obj.cfg == FooConfig(size=7)
    node = ConfigStore.instance().repo["test_widget"]["foo_bar.yaml"].node
    assert node.size == 3 and node.name == "foo_bar"


def test_duplicate_fails_loudly():
    reg, _ = make()
    with pytest.raises(RegistryError, match="duplicate widget name 'foo_bar'"):

        @reg.register("foo_bar", FooConfig)
        class Other:  # noqa: F841
            pass


def test_unknown_name_lists_known_and_closest():
    reg, _ = make()
    with pytest.raises(RegistryError) as e:
        reg.get("foo_baz")
    msg = str(e.value)
    assert (
        "unknown widget 'foo_baz'" in msg and "did you mean 'foo_bar'" in msg and "Known widget names: foo_bar" in msg
    )


def test_unknown_config_key_suggests():
    reg, _ = make()
    with pytest.raises(RegistryError, match=r"'sise' \(did you mean 'size'\?\)"):
        reg.make_config("foo_bar", {"sise": 1})


def test_name_rules():
    reg = Registry("widget")
    with pytest.raises(RegistryError, match="snake_case"):
        reg.register("FooBar")
    with pytest.raises(RegistryError, match="needs a field `name: str = 'other'`"):
        reg.register("other", FooConfig)


def test_base_class_enforced():
    class Base:
        pass

    reg = Registry("widget", base=Base)
    with pytest.raises(RegistryError, match="must subclass Base"):

        @reg.register("thing")
        class NotABase:  # noqa: F841
            pass


def test_multi_group_stores_under_own_key():
    reg = Registry("gadget", group="test_gadgets", multi=True)

    @dataclasses.dataclass
    class GConfig:
        name: str = "gee"

    reg.register("gee", GConfig)(type("GeeGadget", (), {}))
    entry = ConfigStore.instance().repo["test_gadgets"]["gee.yaml"]
    assert entry.package == "test_gadgets.gee"


def test_to_dataclass_types_a_plain_config_once():
    """core.build.to_dataclass: an instance is passed through as it is (not copied, not re-checked),
    None gives the defaults, a mapping or OmegaConf node is built with its keys checked, and an
    unknown key is refused naming where it was and the valid keys."""
    from omegaconf import OmegaConf

    from multion.core.build import to_dataclass

    typed = FooConfig(size=4)
    assert to_dataclass(FooConfig, typed, "widget") is typed
    assert to_dataclass(FooConfig, None, "widget") == FooConfig()
    assert to_dataclass(FooConfig, OmegaConf.create({"size": 5}), "widget") == FooConfig(size=5)
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['sise'\] in widget; valid keys: \['name', 'size'\]"):
        to_dataclass(FooConfig, {"sise": 5}, "widget")
