"""Loading frozen dataclasses from YAML with Drake's `yaml_load_typed`.

`pydrake.common.yaml.yaml_load_typed` builds the schema with no arguments and then assigns the fields one
by one, which a frozen dataclass refuses. `load_frozen` loads into a non-frozen twin of the schema (same
field names, types and defaults, nested dataclasses twinned too) and freezes the result, so the YAML keeps
every check of `yaml_load_typed`: unknown keys are rejected, wrong types too, and a key the file leaves
out keeps the schema's default. Dumping needs no twin: `yaml_dump_typed` reads frozen dataclasses as is.

Every field of a schema needs a default (as for `yaml_load_typed` itself).
"""

import dataclasses
import typing

from pydrake.common.yaml import yaml_load_typed

_TWINS: dict = {}
_SCALARS = (bool, int, float, str)


def _field_types(schema) -> dict:
    return typing.get_type_hints(schema)


def mutable_twin(schema):
    """The non-frozen twin of a (frozen) dataclass schema, cached."""
    if schema not in _TWINS:
        defaults = schema()
        types = _field_types(schema)
        fields = []
        for f in dataclasses.fields(schema):
            ftype, value = types[f.name], getattr(defaults, f.name)
            if dataclasses.is_dataclass(ftype):
                fields.append((f.name, mutable_twin(ftype),
                               dataclasses.field(default_factory=lambda v=value, t=ftype: thaw(v, t))))
            else:
                fields.append((f.name, ftype, dataclasses.field(default=value)))
        _TWINS[schema] = dataclasses.make_dataclass(schema.__name__, fields)
    return _TWINS[schema]


def thaw(value, schema=None):
    """A twin instance holding the values of a (frozen) dataclass instance."""
    schema = schema or type(value)
    types = _field_types(schema)
    return mutable_twin(schema)(**{
        f.name: thaw(getattr(value, f.name), types[f.name]) if dataclasses.is_dataclass(types[f.name])
        else getattr(value, f.name)
        for f in dataclasses.fields(schema)})


def freeze(value, schema):
    """The schema instance holding a twin's values (scalars cast to their field types)."""
    types = _field_types(schema)
    kwargs = {}
    for f in dataclasses.fields(schema):
        ftype, v = types[f.name], getattr(value, f.name)
        if dataclasses.is_dataclass(ftype):
            kwargs[f.name] = freeze(v, ftype)
        else:
            kwargs[f.name] = ftype(v) if ftype in _SCALARS else v
    return schema(**kwargs)


def load_frozen(schema, filename=None, data: str | None = None, child_name: str | None = None,
                defaults=None):
    """`yaml_load_typed` for a frozen dataclass schema; `defaults` is an instance of the schema."""
    loaded = yaml_load_typed(
        schema=mutable_twin(schema), filename=None if filename is None else str(filename), data=data,
        child_name=child_name, defaults=None if defaults is None else thaw(defaults, schema),
        allow_schema_with_no_yaml=True)
    return freeze(loaded, schema)


def yaml_problem(error: Exception) -> str:
    """One line for a YAML syntax error: the problem and where (`line 3, column 7`), not PyYAML's
    several lines with a caret under the text."""
    import yaml

    mark = getattr(error, "problem_mark", None)
    if isinstance(error, yaml.MarkedYAMLError) and mark is not None:
        return f"not valid YAML: {error.problem or error.context} (line {mark.line + 1}, column {mark.column + 1})"
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
    return f"not valid YAML: {lines[0] if lines else type(error).__name__}"
