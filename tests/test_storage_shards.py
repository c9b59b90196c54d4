"""Dataset.read_shard: one shard of one table, the unit a streaming fit holds in memory."""

import numpy as np
import pyarrow as pa
import pytest

from gdbn.datasets.generate import generate_dataset
from gdbn.datasets.storage import load_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("shards") / "data"
    generate_dataset(out, missions=5, regions=3, jammers=1, seed=4, shard_size=2, workers=1)
    return load_dataset(out)


def test_shards_concatenate_to_the_whole_table(dataset):
    assert dataset.n_shards == 3
    for table, kwargs in (("missions", {}), ("steps", {"hypothesis": 1})):
        parts = [dataset.read_shard(table, i, **kwargs) for i in range(dataset.n_shards)]
        whole = dataset.missions() if table == "missions" else dataset.steps(hypothesis=1)
        # compared as DataFrames: NaN (a dropped observation) equals NaN there
        assert pa.concat_tables(parts).to_pandas().equals(whole.to_pandas())
    h0 = dataset.read_shard("steps", 1, ["hypothesis", "sinr_db"], hypothesis=0)
    assert h0.column_names == ["hypothesis", "sinr_db"]
    assert np.all(h0.column("hypothesis").to_numpy() == 0)


@pytest.mark.parametrize(
    ("args", "match"),
    [(("steps", 3), r"index must be an integer in \[0, 3\); got 3"),
     (("steps", -1), "got -1"), (("steps", True), "got True"),
     (("runs", 0), "table must be one of"), (("steps", 0.0), "got 0.0")],
)
def test_bad_shard_requests_name_the_argument(dataset, args, match):
    with pytest.raises(ValueError, match=match):
        dataset.read_shard(*args)
    with pytest.raises(ValueError, match="hypothesis must be 0, 1 or None; got 2"):
        dataset.read_shard("steps", 0, hypothesis=2)
