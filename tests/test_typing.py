"""The package is typed: it ships py.typed, and every public function and method carries
annotations (jaxtyping shapes for arrays) that resolve."""

import importlib
import inspect
import pkgutil
import typing
from pathlib import Path

import jaxslam


def public_modules():
    for info in pkgutil.walk_packages(jaxslam.__path__, "jaxslam."):
        yield importlib.import_module(info.name)


def public_functions():
    """(qualified name, function) of every public function and public method defined in the package."""
    for module in public_modules():
        for name, obj in vars(module).items():
            if name.startswith("_") or getattr(obj, "__module__", None) != module.__name__:
                continue
            if inspect.isfunction(obj):
                yield f"{module.__name__}.{name}", obj
            elif inspect.isclass(obj):
                for attr, member in vars(obj).items():
                    if inspect.isfunction(member) and not attr.startswith("_") and member.__qualname__.startswith(obj.__name__ + "."):
                        yield f"{module.__name__}.{obj.__name__}.{attr}", member


def test_the_package_ships_py_typed():
    assert (Path(jaxslam.__file__).parent / "py.typed").is_file()


def test_every_public_function_is_annotated_and_its_annotations_resolve():
    missing, unresolved = [], []
    for name, fn in public_functions():
        sig = inspect.signature(fn)
        params = [p for p in sig.parameters.values() if p.name not in ("self", "cls")]
        if any(p.annotation is inspect.Parameter.empty for p in params) or sig.return_annotation is inspect.Signature.empty:
            missing.append(name)
            continue
        try:
            typing.get_type_hints(fn)
        except Exception as err:  # an undefined name or a malformed shape string
            unresolved.append(f"{name}: {type(err).__name__}: {err}")
    assert not missing, f"{len(missing)} public functions without full annotations: {', '.join(missing)}"
    assert not unresolved, "annotations that do not resolve:\n" + "\n".join(unresolved)
