"""Shared fixtures: the real KITTI sample (../shared/data, skipped when absent) and small synthetic drives."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("VPC_SHARED_DATA", REPO.parent / "shared" / "data"))
KITTI_SAMPLE = SHARED_DATA / "kitti"


@pytest.fixture(scope="module")
def one_torch_thread():
    """One torch thread for a module: on the shared 2-core machine two threads stall each other under load."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def kitti_sample() -> Path:
    """The real KITTI sample root (tracking 0000 frames 109-153, 2011_09_26 calibration, drive 0001 tracklets)."""
    if not (KITTI_SAMPLE / "tracking" / "training" / "velodyne" / "0000").is_dir():
        pytest.skip(f"real KITTI sample not found at {KITTI_SAMPLE} (set VPC_SHARED_DATA to its data folder)")
    return KITTI_SAMPLE


@pytest.fixture(scope="session")
def object_sample() -> Path:
    """The KITTI root of the real object-benchmark sample (training ids 0-5, 1206, 1497, 1966, 4587)."""
    if not (KITTI_SAMPLE / "object" / "training" / "velodyne").is_dir():
        pytest.skip(f"real KITTI object sample not found at {KITTI_SAMPLE / 'object'} "
                    "(set VPC_SHARED_DATA to its data folder)")
    return KITTI_SAMPLE


@pytest.fixture(scope="session")
def sim00_4_frames(tmp_path_factory) -> Path:
    """The first 4 frames of sim_00 (seed 0), simulated once into a temporary KITTI root."""
    from kitti_io.cli import main

    root = tmp_path_factory.mktemp("sim00_4")
    assert main(["simulate", "--seq", "sim_00", "--out", str(root), "--scans", "4", "--seed", "0"]) == 0
    return root


@pytest.fixture
def constant_corrector():
    """``write(path, change, name="stub")``: save a box corrector (``vpcnet.box_net``, small layers) that says
    ``change`` = (dyaw, scale, shift (3,)) for any input: zero weights, the answer in the last layer's bias, the
    turn-round logit +-30 (surely turned round or not, as ``change``'s turn says)."""
    import json

    import torch

    from vpcnet.box_net import BoxNet, BoxNetConfig, box_targets

    small = BoxNetConfig(mlp1=(8, 16), mlp2=(16, 32), fc=(16,))

    def write(path, change, name: str = "stub") -> None:
        net = BoxNet(small)
        t = box_targets(np.array([change[0]]), np.array([change[1]]), np.array([change[2]]))[0].clone()
        t[0] = 30.0 if t[0] > 0.5 else -30.0
        with torch.no_grad():
            net.out.bias.copy_(t)
        torch.save({"model": net.state_dict(), "model_config": json.dumps(small.to_dict()), "name": name}, path)

    return write


@pytest.fixture
def tiny_canon_partials(tmp_path_factory, monkeypatch):
    """``scripts/canon_cd.py``'s procedural partials (used by its tests and by ``scripts/corrector_turns.py``) drawn
    from a tiny split, in a data cache of the session's."""
    import canon_cd
    from vpcnet.data import DataConfig

    tiny = DataConfig(n_train=4, n_val=2, n_test=2, gt_points=2048, depth_views=2, lidar_views=2)
    monkeypatch.setenv("VPC_DATA_CACHE", str(tmp_path_factory.getbasetemp() / "data_cache"))
    real = canon_cd.val_partials
    monkeypatch.setattr(canon_cd, "val_partials", lambda n, split="val": real(n, split=split, data=tiny))


# Standard KITTI axes: camera x = -velodyne y, camera y = -velodyne z, camera z = velodyne x.
VELO_TO_CAM_ROT = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def _fmt(a) -> str:
    return " ".join(f"{v:.12e}" for v in np.ravel(a))


def write_tracking_calib(path: Path, R_rect: np.ndarray, Tr: np.ndarray) -> None:
    P = np.hstack([np.eye(3), np.zeros((3, 1))])
    lines = [f"P{i}: {_fmt(P)}" for i in range(4)]
    lines += [f"R_rect {_fmt(R_rect)}", f"Tr_velo_cam {_fmt(Tr)}",
              f"Tr_imu_velo {_fmt(np.hstack([np.eye(3), np.zeros((3, 1))]))}"]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


def box_car_points(seed: int, n: int, half_length: float = 2.0) -> np.ndarray:
    """(n, 3) points on the faces of a car-sized box (length 2 * half_length, width 1.8, height 1.5 m, bottom at 0)
    with a lower bonnet (x > 1.2 m: heights x 0.7), so that front and back differ and yaw and shifts are determined."""
    rng = np.random.default_rng(seed)
    p = rng.uniform([-half_length, -0.9, 0.0], [half_length, 0.9, 1.5], size=(n, 3))
    face = rng.integers(0, 3, n)
    p[face == 0, 0] = np.where(rng.uniform(size=(face == 0).sum()) < 0.5, -half_length, half_length)
    p[face == 1, 1] = np.where(rng.uniform(size=(face == 1).sum()) < 0.5, -0.9, 0.9)
    p[face == 2, 2] = 1.5
    p[p[:, 0] > 1.2, 2] *= 0.7
    return p


@pytest.fixture
def tiny_tracking(tmp_path) -> Path:
    """A KITTI root with tracking sequence 0003: frames 0-2, identity rectification, standard axes.

    Car track 7 sits at velodyne bottom centre (10, 2, -1.6), l 4, w 2, h 1.5, heading +x in all three
    frames; velodyne x,y,z maps to camera (-y, -z, x), so its label location is (-2, 1.6, 10) and
    rotation_y = -pi/2 (rz = -ry - pi/2 = 0). Frame 0 holds 5 points inside it, frame 1 holds 3, frame
    2 none. A Van (track 8) is labelled in frame 0 only, a DontCare line too.
    """
    root = tmp_path / "kitti"
    tr = root / "tracking" / "training"
    write_tracking_calib(tr / "calib" / "0003.txt", np.eye(3), np.hstack([VELO_TO_CAM_ROT, np.zeros((3, 1))]))
    inside = np.array([[10.0, 2.0, -1.0], [11.9, 2.9, -0.2], [8.1, 1.1, -1.55], [9.0, 2.5, -1.5], [10.5, 1.5, -0.5]])
    outside = np.array([[12.1, 2.0, -1.0], [10.0, 3.1, -1.0], [10.0, 2.0, 0.0], [10.0, 2.0, -1.7], [30.0, 0.0, 0.0]])
    scans = [np.vstack([inside, outside]), np.vstack([inside[:3], outside]), outside]
    for f, pts in enumerate(scans):
        arr = np.hstack([pts, np.full((len(pts), 1), 0.5)]).astype(np.float32)
        p = tr / "velodyne" / "0003" / f"{f:06d}.bin"
        p.parent.mkdir(parents=True, exist_ok=True)
        arr.tofile(p)
    car = "Car 0 1 -1.0 100 100 200 200 1.5 2.0 4.0 -2.0 1.6 10.0 -1.5707963267948966"
    lines = [f"{f} 7 {car}" for f in range(3)]
    lines.append("0 8 Van 0 0 0.0 0 0 10 10 2.0 2.0 5.0 5.0 1.7 20.0 0.0")
    lines.append("1 -1 DontCare -1 -1 -10 0 0 10 10 -1 -1 -1 -1000 -1000 -1000 -10")
    (tr / "label_02").mkdir(parents=True)
    (tr / "label_02" / "0003.txt").write_text("\n".join(lines) + "\n")
    return root


# ------------------------------------------------------------------------------------- slow marker
# `pytest -m "not slow"` (the quick loop, under a minute on the 2-core machine) leaves these out; `make test`
# (plain `pytest`) runs everything. Marked here, by module file or by test name (parameters ignored), so
# the test files need no edits. The times are those of one full `pytest --durations=0` run on the 2 shared cores
# (setup included); a test was marked when it took a second or more, or needs a slow module fixture, and
# the long tail below.
SLOW_MODULES = {
    "test_sim_drive.py": "every test simulates or reads a whole simulated drive (24 s)",
    "test_vpcnet_ddp.py": "two-process DDP training with gloo (32 s)",
    "test_vpcnet_train.py": "real training runs, resumed and uninterrupted (16 s)",
    "test_harness_shape.py": "module fixtures simulate a world and run harness shape with MMD (11 s)",
    "test_demo_reproduces.py": "makes sim_00 in the cache on first use (2-3 min) and registers 5 frames",
    "test_vpcnet_drive_crops.py": "simulates a drive for the training split (15 s)",
}
_SIM = "simulates a drive (the LiDAR ray casting)"
_TRAIN = "trains a tiny network for a few steps"
_RUN = "a whole harness run end to end"
SLOW_TESTS = {
    # harness: whole runs, completeness (the visible-overlap estimator on every crop), worker pools
    "test_harness_registration.py::test_completeness_table_and_an_independent_recomputation": "completeness run (58 s)",
    "test_harness_registration.py::test_completeness_cli": "completeness run (49 s)",
    "test_harness_registration.py::test_workers_give_the_same_pairs": "spawns an ICP pool (5 s)",
    "test_harness_registration.py::test_cli_template_run_writes_every_output": _RUN + ", with figures (3 s)",
    "test_harness_multi.py::test_workers_are_one_pool_and_give_identical_pairs": "spawns an ICP pool (6 s)",
    "test_harness_multi.py::test_rerun_continues_and_skips_finished_sequences": _RUN + " twice (2 s)",
    "test_harness_multi.py::test_completeness_over_two_sequences_pooled": "two completeness runs (2 s)",
    "test_export_pcn.py::test_the_layout_and_the_canonical_frame_on_a_simulated_drive": _SIM + " of two frames (7 s)",
    "test_executor.py::test_local_pool_and_dask_local_cluster_give_byte_identical_pairs":
        "an ICP pool and a dask LocalCluster of 2 processes each (16 s)",
    "test_harness_overlap.py::test_ratio_does_not_depend_on_the_number_of_returns": "dense ray casting (4 s)",
    "test_harness_overlap.py::test_visible_overlap_matches_the_ray_cast_truth_behind_an_occluder": "ray casting (2 s)",
    "test_harness_overlap.py::test_visible_share_of_a_box_counts_the_faces_facing_the_sensor": "ray casting (2 s)",
    "test_harness_reporting.py::test_registration_examples_have_units_and_say_flipped": "draws the figures (2 s)",
    "test_harness_reporting.py::test_scan_to_model_rotation_not_estimated_by_hand": _RUN + " (2 s)",
    "test_faults_harness.py::test_a_full_disk_during_completeness_names_the_file_and_a_rerun_ends_as_a_clean_run":
        "three completeness runs, each cut and resumed (4 s)",
    "test_faults_harness.py::test_sub_runs_take_no_lock_of_their_own": "a --compare run (2 s)",
    "test_faults_runs.py::test_a_killed_run_with_workers_leaves_no_process_alive":
        "a CLI subprocess with an ICP pool of 2, killed (5 s each)",
    "test_faults_runs.py::test_shape_and_pose_scoring_say_their_progress_when_piped": "a shape and a pose run (4 s)",
    "test_faults_runs.py::test_completeness_writes_summary_md_and_older_runs_still_read": "a completeness run (4 s)",
    "test_faults_runs.py::test_a_plugin_whose_completions_have_2_points_is_one_line_and_leaves_the_folder_as_it_was":
        "six refused runs and a completeness run (2 s)",
    "test_icp_backends.py::test_yaw_backend_recovers_a_yaw_motion_and_cannot_tilt": "the yaw solver's gates (3 s)",
    "test_pose.py::test_run_pose_on_sim_00": _SIM + " and runs harness pose (10 s)",
    "test_verdict_summaries.py::test_pose_summary_on_the_sim_frames_opens_with_the_verdicts":
        _SIM + " and runs harness pose (12-20 s)",
    "test_verdict_summaries.py::test_shape_summary_of_one_track_makes_no_verdict": "a harness shape run (5 s)",
    "test_verdict_summaries.py::test_completeness_summary_of_one_track_makes_no_verdict": "a completeness run (6 s)",
    "test_verdict_summaries.py::test_pooled_completeness_summary_opens_with_the_verdict":
        "two completeness runs on the KITTI sample (2 s)",
    "test_verdict_summaries.py::test_follow_summary_of_one_track_makes_no_verdict": "a harness follow run (2 s)",
    "test_verdict_summaries.py::test_shape_verdicts_hand_checked_and_written_first": "track bootstraps (2 s)",
    "test_readme_commands.py::test_the_tables_command_runs_as_written_on_the_committed_results":
        "harness tables over every committed result (57 s)",
    "test_readme_commands.py::test_the_real_sample_commands_run_as_written":
        "the README's runs on the KITTI sample (13 s)",
    # kitti_io and its simulator
    "test_faults_sim.py::test_killed_run_resumes_to_the_same_bytes": _SIM + " (the module's reference, 21 s)",
    "test_faults_sim.py::test_disk_full_then_truncated_frames_are_redone": _SIM + " (10 s)",
    "test_faults_sim.py::test_stub_of_the_old_code_without_files_is_used": _SIM + " (6 s)",
    "test_faults_sim.py::test_unfinished_drive_of_other_settings_is_replaced": _SIM + " (4 s)",
    "test_faults_sim.py::test_second_run_waits_for_the_first": "needs the simulated reference drive",
    "test_faults_sim.py::test_complete_drive_is_read_without_the_lock": "needs the simulated reference drive",
    "test_sim_split.py::test_simulation_is_an_explicit_step": _SIM + " (4 s)",
    "test_sim_street.py::test_ego_turns_within_city_bounds": "five 300-frame streets (4-6 s)",
    "test_sim_street.py::test_routes_have_turns_bends_intersections_and_lane_changes": "eight routes (3-5 s)",
    "test_sim_street.py::test_no_two_vehicles_and_no_vehicle_and_the_ego_ever_touch":
        "overlap tests at every frame (1-2 s)",
    "test_sim_street.py::test_vehicles_rotate_relative_to_the_ego_between_frames": "seven 100-frame streets (1.4 s)",
    "test_sim_vehicles.py::test_closed_two_manifold_outward": "mesh checks of 48 vehicles (8 s)",
    "test_sim_vehicles.py::test_winding_numbers_inside_one_outside_zero": "winding numbers on dense grids (2 s)",
    "test_cli_kitti_io.py::test_real_extract_all_45_frames": "extracts all 45 frames of the KITTI sample (3 s)",
    "test_faults_kitti_io.py::test_extract_write_failure_at_every_write_then_resume_is_byte_identical":
        "one extract per write (2 s)",
    # vpcnet: training, checkpoints, inference at every preset
    "test_faults_vpcnet.py::test_cut_off_checkpoint_resumes_from_the_previous_one": _TRAIN + " (12 s)",
    "test_faults_vpcnet.py::test_checkpoint_whose_tensors_do_not_fit_falls_back_too": _TRAIN + " (4 s)",
    "test_faults_vpcnet.py::test_full_disk_while_checkpointing_keeps_the_last_one_and_a_rerun_continues":
        _TRAIN + " (8 s)",
    "test_faults_vpcnet.py::test_eval_writes_runs_by_default_and_weights_json_only_when_asked":
        "vpcnet eval runs (3 s)",
    "test_faults_vpcnet.py::test_no_loadable_checkpoint_is_one_line_naming_it": _TRAIN + " (2 s)",
    "test_faults_vpcnet.py::test_non_finite_weights_are_refused_by_the_one_loader": _TRAIN + " (2 s)",
    "test_vpcnet_baselines.py::test_a_few_steps_lower_the_loss": _TRAIN + " (2 s)",
    "test_vpcnet_infer.py::test_infer_equals_forward_at_each_preset_on_padded_batches": "every preset's network (9 s)",
    "test_faults_vpcnet.py::test_eval_and_train_take_the_folder_lock": "builds the module's data cache when first",
    "test_faults_vpcnet.py::test_full_disk_during_export_leaves_the_old_weights":
        "builds the module's data cache when first",
    "test_faults_vpcnet.py::test_full_disk_during_eval_keeps_whole_files_and_a_rerun_matches": "vpcnet eval runs (1 s)",
    "test_registration_stability.py::test_the_saved_transforms_recompute_the_errors": _RUN + " on the sample (5 s)",
    "test_registration_stability.py::test_the_stability_figures_are_counted_in_the_summary": _RUN + " on the sample",
    "test_registration_stability.py::test_no_stability_leaves_the_cells_empty_and_an_older_folder_is_refused_by_a_"
    "default_run": _RUN + " on the sample, three times (2 s)",
    "test_box_net.py::test_resumed_run_equals_uninterrupted_and_exports": "trains a box corrector twice (4 s)",
    "test_canon_cd_script.py::test_an_identity_corrector_changes_nothing": "completes 24 partials (2 s)",
    "test_corrector_turns_script.py::test_known_answers": "builds a split, 32 corrector answers (1 s)",
    "test_pose.py::test_the_track_heading_vote_turns_the_rows_boxes_its_tracks_say": "two pose runs (2 s)",
    "test_tracked_source.py::test_tracked_boxes_are_the_detected_boxes_corrected_then_voted_along_their_tracks":
        "simulates 4 frames (10 s)",
    "test_tracked_source.py::test_a_registration_run_completes_in_the_tracked_boxes": "two registration runs (2 s)",
    "test_still_below.py::test_a_gated_run_is_the_ungated_run_with_the_sparse_pairs_at_the_still_baseline":
        "simulates 4 frames, two two-stage registration runs (16 s)",
}
# The long tail, 0.5-1.5 s each, left out so that the quick loop stays under a minute on a loaded machine. The
# quick loop keeps one registration run (test_pairs_errors_and_notes), the resume test, the executor's order
# and bad-address tests and the multi-sequence pooled summary.
_TAIL = "0.5-1.5 s"
SLOW_TESTS.update({t: _TAIL for t in (
    "test_agreement.py::test_scores_and_runs_read_from_a_results_folder",
    "test_cli_kitti_io.py::test_real_info",
    "test_faults_harness.py::test_a_full_disk_at_pairs_csv_keeps_the_pairs_and_a_rerun_ends_as_a_clean_run",
    "test_faults_harness.py::test_completeness_into_a_registration_folder_is_refused_and_leaves_it_unchanged",
    "test_harness_compare.py::test_compare_runs_every_variant_side_by_side",
    "test_harness_mmd.py::test_equals_brute_force_procedural_cars",
    "test_harness_mmd.py::test_equals_brute_force_random_and_shape_like",
    "test_harness_multi.py::test_timings_of_a_single_run",
    "test_harness_overlap.py::test_completeness_cli_estimator_options",
    "test_harness_overlap.py::test_completeness_uses_the_visible_estimator_and_keeps_coverage",
    "test_harness_registration.py::test_cli_accepts_the_weights_file_of_the_right_preset",
    "test_harness_registration.py::test_cli_bad_input_is_one_line_and_exit_2",
    "test_harness_registration.py::test_cli_runs_the_shipped_baselines",
    "test_harness_registration.py::test_completions_are_cached_and_reused",
    "test_harness_registration.py::test_scan_to_model_protocol_columns_and_an_independent_recomputation",
    "test_harness_reporting.py::test_counts_and_the_rows_without_them_match_a_hand_computation",
    "test_harness_reporting.py::test_error_distributions_have_units_and_count_the_zeros",
    "test_harness_reporting.py::test_robustness_legend_hides_no_point",
    "test_harness_robustness.py::test_partials_show_the_requested_share_of_the_surface",
    "test_harness_robustness.py::test_run_writes_table3_with_the_per_shape_means",
    "test_icp_backends.py::test_fitness_and_rmse_are_open3d_s_definition_for_every_backend",
    "test_pose.py::test_refinement_recovers_a_flipped_shifted_box",
    "test_scan_to_model.py::test_yaw_hypotheses_recover_a_larger_rotation",
    "test_sim_vehicles.py::test_same_bytes_in_a_fresh_process",
    "test_sim_vehicles.py::test_same_seed_same_bytes_different_seed_different_shape",
    "test_sim_vehicles.py::test_wheels_on_the_ground_in_arches_body_clears",
    "test_vpcnet_model.py::test_a_few_training_steps_lower_the_loss",
    "test_vpcnet_model.py::test_fps_matches_reference",
)})
# 2026-12-25 (issue 32: the quick loop under 60 s on the quiet machine; it took 81 s): the tests of a second or
# more in a quiet `pytest -m "not slow" --durations=0`, and the simulator's street tests of 0.8-0.9 s. The import
# contract, the slow-list check and the two-stage protocol's test stay in the quick loop (1.1-1.3 s each).
SLOW_TESTS.update({
    "test_mmd_references_checksum.py::test_the_baseline_build_is_the_same_with_one_or_two_threads_in_a_fresh_process":
        "builds the MMD references in a fresh process, twice (5.7 s)",
    "test_mmd_references_checksum.py::test_the_portable_build_is_stable_and_pinned":
        "builds the MMD references (3.5 s)",
    "test_mmd_references_checksum.py::test_the_shape_summary_records_the_checksum_and_says_it_differs":
        "a harness shape run (1.5 s)",
    "test_readme_commands.py::test_the_readme_python_example_runs_as_written": "the README's Python example (2.6 s)",
    "test_harness_mmd.py::test_procedural_references_cached_and_as_the_data_split":
        "builds the procedural references (2.4 s)",
    "test_pcn_set.py::test_round_trip_of_a_drive_with_overlapping_boxes": "exports and registers a drive twice (1.4 s)",
    "test_sim_street.py::test_relative_yaw_against_the_real_tracking_labels":
        "simulated streets against the real labels (1.3 s)",
    "test_sim_street.py::test_parked_share_like_a_city_drive": "four streets, frame by frame (0.9 s)",
    "test_sim_street.py::test_sway_draw_gives_the_asked_yaw_rate": "a 50 km sway draw (0.9 s)",
    "test_sim_street.py::test_same_seed_same_street_other_seed_another":
        "two streets of one seed and one of another (0.8 s)",
})


def pytest_collection_modifyitems(config, items):
    for item in items:
        path, _, rest = item.nodeid.partition("::")
        module = path.rsplit("/", 1)[-1]
        test = f"{module}::{rest.split('[', 1)[0]}"
        if module in SLOW_MODULES or test in SLOW_TESTS:
            item.add_marker(pytest.mark.slow)
