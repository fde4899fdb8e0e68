"""The oracle: conformance vectors that another DOP implementation checks itself against.

    refdop-oracle export DIR                  write the suite (manifest + .npy)
    refdop-oracle run DIR --out RESULTS       refdop's own outputs, as results
    refdop-oracle check DIR --results OTHER   compare; exit 0 only if all pass
    refdop-oracle schema                      the manifests' JSON Schema
    refdop-oracle bands --task nav ...        statistical bands of whole runs
    refdop-oracle check --bands B --results OTHER   compare against the bands

(`python -m refdop.oracle` is the same program.) docs/oracle.md documents the format,
every tolerance and how to wire the check into another project's CI; docs/spec/
specifies every computation the cases exercise.
"""

from refdop.oracle.suite import SCHEMA, SCHEMA_VERSION, Case, OracleError

__all__ = ["SCHEMA", "SCHEMA_VERSION", "Case", "OracleError"]
