#!/usr/bin/env python3
"""Compare the tables of two thermoflow output directories row for row with DuckDB.

    python scripts/compare-tables.py OUT_A OUT_B

For points, scans, elements and element_points: the row count of each side and of
`A EXCEPT ALL B` and `B EXCEPT ALL A` (multisets, so duplicated rows count). Exits 1 when
any table differs. Lineage metadata is not compared (it is Parquet key-value metadata, not
table contents).
"""
import sys
import duckdb

TABLES = ["points", "scans", "elements", "element_points"]


def relation(out: str, table: str) -> str:
    return f"read_parquet('{out}/{table}/**/*.parquet', hive_partitioning = true, union_by_name = true)"


def main() -> int:
    if len(sys.argv) != 3:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    a, b = sys.argv[1], sys.argv[2]
    con = duckdb.connect()
    differ = False
    for t in TABLES:
        ra, rb = relation(a, t), relation(b, t)
        na = con.sql(f"SELECT count(*) FROM {ra}").fetchall()[0][0]
        nb = con.sql(f"SELECT count(*) FROM {rb}").fetchall()[0][0]
        ab = con.sql(f"SELECT count(*) FROM (SELECT * FROM {ra} EXCEPT ALL SELECT * FROM {rb})").fetchall()[0][0]
        ba = con.sql(f"SELECT count(*) FROM (SELECT * FROM {rb} EXCEPT ALL SELECT * FROM {ra})").fetchall()[0][0]
        same = ab == 0 and ba == 0 and na == nb
        differ |= not same
        print(f"{t:<15} rows {na} / {nb}   A-B {ab}   B-A {ba}   {'identical' if same else 'DIFFERENT'}")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
