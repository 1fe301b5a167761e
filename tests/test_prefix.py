"""The version check: a retrained prefix compared with a committed run file, value by value."""

from study.prefix import first_difference

COMMITTED = "episode,a,b\n0,1,2\n1,3,4\n2,5,6\n3,7,8\n"


def test_an_equal_prefix_is_equal_on_the_committed_columns_and_ignores_a_new_column():
    retrained = "episode,a,new,b\n0,1,x,2\n1,3,y,4\n2,5,z,6\n"
    got = first_difference(COMMITTED, retrained, 2)
    assert got["equal"] and got["rows_compared"] == 3 and got["first_column"] == ""


def test_the_first_difference_is_row_major_in_the_committed_column_order():
    retrained = "episode,b,a\n0,2,1\n1,4.0,3.5\n2,6,5\n"
    got = first_difference(COMMITTED, retrained, 2)
    assert not got["equal"]
    assert (got["first_episode"], got["first_column"], got["committed"], got["retrained"]) == ("1", "a", "3", "3.5")


def test_a_missing_row_or_column_is_a_difference():
    short = first_difference(COMMITTED, "episode,a,b\n0,1,2\n", 2)
    assert not short["equal"] and short["first_episode"] == "1" and short["first_column"] == "episode"
    lost = first_difference(COMMITTED, "episode,a\n0,1\n", 0)
    assert not lost["equal"] and lost["first_column"] == "b"
