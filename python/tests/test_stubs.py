"""The type stubs describe the module as built: the same names, methods and properties."""

import ast
import inspect

from conftest import REPO

import sphere
import sphere._sphere as native

STUBS = REPO / "python" / "sphere" / "__init__.pyi"


def stub_tree():
    return ast.parse(STUBS.read_text())


def test_every_public_name_has_a_stub_and_back():
    tree = stub_tree()
    names = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.AnnAssign):
            names.add(node.target.id)
    assert set(sphere.__all__) <= names, set(sphere.__all__) - names
    # Stubbed names that are not type aliases exist in the package.
    aliases = {"PathLike", "Calib", "Backend"}
    assert names - aliases <= set(dir(sphere)), names - aliases - set(dir(sphere))


def test_class_members_match():
    for node in stub_tree().body:
        if not isinstance(node, ast.ClassDef) or node.name == "SphereError":
            continue
        cls = getattr(native, node.name)
        stubbed = {
            f.name for f in node.body if isinstance(f, ast.FunctionDef) and f.name != "__init__"
        }
        public = {n for n in dir(cls) if not n.startswith("_")}
        assert stubbed == public, (node.name, stubbed ^ public)
        # Parameters of the constructor and the methods (properties have none).
        for f in node.body:
            if not isinstance(f, ast.FunctionDef) or any(
                isinstance(d, ast.Name) and d.id == "property" for d in f.decorator_list
            ):
                continue
            stub_params = [a.arg for a in f.args.args + f.args.kwonlyargs][1:]
            target = cls if f.name == "__init__" else getattr(cls, f.name)
            real = [p for p in inspect.signature(target).parameters if p != "self"]
            assert stub_params == real, (node.name, f.name, stub_params, real)


def test_function_parameters_match():
    for node in stub_tree().body:
        if isinstance(node, ast.FunctionDef):
            stub_params = [a.arg for a in node.args.args + node.args.kwonlyargs]
            real = list(inspect.signature(getattr(sphere, node.name)).parameters)
            assert stub_params == real, (node.name, stub_params, real)


def test_docstrings():
    for name in sphere.__all__:
        obj = getattr(sphere, name)
        if callable(obj):
            assert (obj.__doc__ or "").strip(), f"{name} has no docstring"
