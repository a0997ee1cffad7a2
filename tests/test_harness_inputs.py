"""Crops and pairs a harness run reads (harness.inputs.crops): class names and absent classes."""
import pytest


def test_class_names_match_case_insensitively_and_an_absent_class_is_an_error(tiny_tracking):
    from harness.inputs.crops import load_crops
    from kitti_io.crops import parse_classes
    from kitti_io.errors import DataError
    from kitti_io.sequences import open_sequence

    assert parse_classes("car, VAN,person_sitting,MyThing") == ("Car", "Van", "Person_sitting", "MyThing")
    drive = open_sequence("tracking_0003", tiny_tracking)
    assert sorted(load_crops(drive, classes=parse_classes("car")).crops) == [(0, 7), (1, 7), (2, 7)]
    with pytest.raises(DataError, match=r"no object of class Cyclist .*its classes: Car \(1 track\), Van \(1 track\)"):
        load_crops(drive, classes=("Cyclist",))
