"""What an asset check returns: one `CheckResult` per check and part, with one `Row` per UV
island (or island pair), plain numbers only so that `to_json` is `json.dumps`-ready."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

PASS, FAIL, INFO, UNDECIDED, NOT_APPLICABLE = "pass", "fail", "info", "undecided", "not applicable"
STATUSES = (PASS, FAIL, INFO, UNDECIDED, NOT_APPLICABLE)


@dataclass
class Row:
    """One island (`island`) or one island pair (`pair`, seams) of one check."""

    status: str
    figure: float | None
    island: int | None = None
    pair: tuple[int, int] | None = None
    mirrored: bool | tuple[bool, bool] | None = None
    values: dict[str, float | int | str | None] = field(default_factory=dict)
    """The row's other figures (counts, percentiles), named with their unit
    ("median_deg", "triangles", "confidence")."""


@dataclass
class CheckResult:
    """One check on one part.

    `figure` is the part's headline number in `unit` (the worst island's, unless `figure_name`
    says otherwise), `tolerance` the number it is held to (None for information), `fix` one
    sentence for the artist when the status is fail (or what an engine would do, for info).
    """

    name: str
    part: str
    status: str
    figure: float | None
    unit: str
    figure_name: str
    tolerance: float | None
    message: str
    fix: str | None = None
    rows: list[Row] = field(default_factory=list)
    values: dict[str, float | int | str | None] = field(default_factory=dict)

    def __post_init__(self):
        assert self.status in STATUSES, self.status
        for row in self.rows:
            assert row.status in STATUSES, row.status

    @property
    def failed(self) -> bool:
        return self.status == FAIL

    def failing_rows(self) -> list[Row]:
        return [r for r in self.rows if r.status == FAIL]

    def to_json(self) -> dict:
        out = asdict(self)
        for row in out["rows"]:
            if row["pair"] is not None:
                row["pair"] = list(row["pair"])
            if isinstance(row["mirrored"], tuple):
                row["mirrored"] = list(row["mirrored"])
        return out


def not_applicable(
    name: str, part: str, why: str, unit: str = "", figure_name: str = ""
) -> CheckResult:
    return CheckResult(name, part, NOT_APPLICABLE, None, unit, figure_name, None, why)


def worst_status(statuses) -> str:
    """fail > undecided > pass > info > not applicable: the part's status from its rows."""
    order = (FAIL, UNDECIDED, PASS, INFO, NOT_APPLICABLE)
    statuses = set(statuses)
    return next((s for s in order if s in statuses), NOT_APPLICABLE)
