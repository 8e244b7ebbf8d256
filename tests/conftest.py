"""Shared test configuration: ``slow`` tests run only with ``--runslow``; each pytest-xdist
worker runs on its own core; compiled programs are kept in a persistent cache under the
repository's ``.cache/jax``; every test gets one tier marker (``unit``, ``integration`` or
``notebook``, see :func:`pytest_collection_modifyitems`)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

# The test run owns its processes and runs them as the command does
# (jaxtissue.configure_cpu): worker k of ``pytest -n N`` takes core k of the machine (round
# robin; workers started at the same instant could otherwise both pick the same core), with
# no intra-op threads. Before any jax array: the backend reads the setting once.
_worker = os.environ.get("PYTEST_XDIST_WORKER", "")
if _worker.startswith("gw") and _worker[2:].isdigit() and hasattr(os, "sched_setaffinity"):
    _cores = sorted(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {_cores[int(_worker[2:]) % len(_cores)]})

# JAX's persistent compilation cache: a program compiled once (by any test, worker or child
# interpreter, which inherit the environment) is read back from disk instead of compiled
# again, in this run and the next. Set through the environment, before JAX is imported, so
# that the command lines run in subprocesses use it too; a cache dir of the user's own wins.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR",
                      str(Path(__file__).resolve().parents[1] / ".cache" / "jax"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.1")
if "jax" in sys.modules:  # imported already by a plugin: the environment came too late
    import jax

    jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
    jax.config.update("jax_persistent_cache_min_compile_time_secs",
                      float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))

import jaxtissue  # noqa: E402  (after the environment above, which jax reads at its import)

jaxtissue.configure_cpu()


@pytest.fixture(autouse=True, scope="module")
def _clear_jax_caches():
    """Drop every compiled program after each test module: a worker otherwise keeps all of
    them for its whole run, and XLA's CPU compiler has crashed late in such long runs."""
    yield
    import gc

    import jax

    jax.clear_caches()
    gc.collect()


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", default=False, help="run tests marked slow")


# Test tiers. ``notebook``: the executed notebooks. ``unit``: the quick tier, checks of one
# function or module at small sizes that compile little, chosen so that ``pytest -n 2 -m unit``
# runs in a few minutes on two cores and still reaches every module of the package
# (docs/development.md): the whole modules and the named tests of QUICK (a name is a test
# function, or one parametrisation of it). ``integration``: everything else (whole runs through
# the command line, the drivers, files and processes, long compilations, statistical
# ensembles), and any test that starts interpreters through INTEGRATION_FIXTURES. ``slow`` comes
# on top of the tier: set by the tests themselves, or here for the tests listed in heavy.txt.
ALL = None
QUICK = {
    "test_params": ALL, "test_cli_misc": ALL, "test_io": ALL, "test_lattice": ALL,
    "test_kinetics": ALL, "test_tissue_render": ALL, "test_bifurcation": ALL,
    "test_tissue_mesh": ALL, "test_annotations": ALL,
    "test_transport_hopping": {
        "test_at_large_counts_the_step_approaches_the_deterministic_flux",
        "test_a_step_past_its_bound_is_refused_with_alpha_dt_and_the_value",
        "test_hopping_is_an_option_of_the_coupling_and_of_the_command_line",
        "test_same_key_same_hops_and_hopping_needs_a_key",
        "test_the_sweep_refuses_a_hopping_point_past_the_bound_before_running",
        "test_the_moves_have_the_multinomial_variances"},
    "test_analysis": {
        "test_find_peaks_keeps_only_peaks_significant_against_the_seed_spread", "test_bad_input",
        "test_phases_use_one_band_for_all_cells", "test_white_noise_flat_at_the_right_level",
        "test_ar1_lorentzian", "test_window_phases_under_jit_and_vmap",
        "test_sinusoid_in_noise_peak_and_harmonics", "test_welch_matches_scipy_and_parseval",
        "test_welch_vmap_axis_and_average", "test_phases_of_a_sinusoid_and_order_parameters"},
    "test_cli_checks": {
        "test_bad_options_are_named_with_plain_numbers",
        "test_memory_check_passes_where_the_system_does_not_say",
        "test_runs_bigger_than_the_memory_are_refused_up_front[dde]",
        "test_runs_bigger_than_the_memory_are_refused_up_front[hopf]",
        "test_runs_bigger_than_the_memory_are_refused_up_front[stability]",
        "test_runs_bigger_than_the_memory_are_refused_up_front[spectrum]",
        "test_out_that_is_a_file_or_unwritable_fails_first", "test_parse_assignments",
        "test_every_command_records_options_and_provenance[dde]",
        "test_every_command_records_options_and_provenance[hopf]"},
    "test_cost": {
        "test_a_chunked_run_is_refused_after_its_first_timed_chunk_and_its_checkpoint_resumes",
        "test_outside_a_limit_a_long_rate_is_never_refused",
        "test_more_processes_than_lanes_are_refused_before_any_start"},
    "test_dde": {"test_bad_input", "test_solve_chunked_resumes_from_its_checkpoint",
                 "test_advance_with_args_changing_between_calls",
                 "test_solve_chunked_equals_solve"},
    "test_driver": {
        "test_a_true_record_ends_the_run_after_that_chunk_without_a_checkpoint",
        "test_run_coupled_does_not_compile_again_for_new_parameters",
        "test_dde_solve_chunked_does_not_compile_again_for_new_parameters"},
    "test_linear_noise": {
        "test_spatial_modes_diagonalise_the_coupling_and_group_degenerate_modes",
        "test_bad_input_raises_parameter_errors_naming_it",
        "test_noise_covariance_is_the_reaction_lists",
        "test_without_T_every_mode_has_the_lone_cell_spectrum"},
    "test_patterns": {
        "test_dominant_wavelength_of_plane_waves",
        "test_order_parameter_of_random_phases_scales_as_one_over_sqrt_c",
        "test_order_parameters_of_synchrony_and_two_clusters",
        "test_bad_input_names_the_argument",
        "test_correlation_length_interpolates_skips_empty_bins_and_reports_no_crossing",
        "test_four_cell_vertices", "test_one_core_on_the_periodic_stripe",
        "test_phase_distribution_peaks_at_the_planted_phase_and_integrates_to_one",
        "test_boundary_and_dead_slots_give_no_charge"},
    "test_ssa": {"test_bad_input_names_what_is_wrong", "test_prefilled_queue_bad_input",
                 "test_uniforms_pass_moment_and_serial_correlation_checks",
                 "test_queue_overflow_raises_with_lane_and_capacity",
                 "test_counts_never_negative_and_user_propensity_error"},
    "test_ssa_divide": {
        "test_duplicate_reaction_names_are_refused", "test_genes_are_validated",
        "test_divide_padding_touches_no_lane"},
    "test_ssa_rates": {"test_per_lane_rates_must_match_the_lanes"},
    "test_ssa_repress": {
        "test_thinning_leaves_the_convert_networks_tables_unchanged",
        "test_a_lane_at_another_system_size_is_the_network_of_that_size",
        "test_thinning_is_checked_where_it_is_declared",
        "test_the_repress_networks_have_the_model_reactions"},
    "test_ssa_slow_scale": {
        "test_bad_input_names_what_is_wrong", "test_fast_law_equals_the_master_equation",
        "test_dimer_recursion_equals_direct_logsumexp_and_large_Y_stays_finite"},
    "test_tissue_guard": {"test_the_cheap_test_sees_moves_that_fold_a_thin_or_concave_cell"},
    "test_tissue_mechanics": {
        "test_regular_hexagon_energy_and_force_closed_form",
        "test_energy_non_increasing_without_noise[0.3]", "test_pinned_vertices_never_move",
        "test_threshold_vertices_below_F0_do_not_move",
        "test_forces_equal_finite_differences_of_the_energy"},
    "test_tissue_proliferation": {
        "test_every_cell_of_a_stripe_divides_validly[free]",
        "test_growth_of_reference_areas_is_linear",
        "test_only_large_cells_divide_and_at_most_max_divisions"},
    "test_tissue_topology": {"test_no_t1_on_long_edges_or_at_the_pinned_boundary",
                             "test_shared_edge_slots_before_and_after_a_t1",
                             "test_one_forced_t1_on_a_patch"},
    # Quick checks from the modules of whole runs: inputs refused before any work, listings.
    "test_sync_stability": {"test_bad_input"},
    "test_cli_run": {"test_list_names_every_scenario_with_its_parameters",
                     "test_bad_input_is_one_line_error_before_any_work",
                     "test_help_names_every_scenario_that_list_shows"},
    "test_sweep": {"test_classify_is_elementwise_and_reads_nan_at_rest_as_rest",
                   "test_bad_param_is_one_line_exit_2",
                   "test_a_range_outside_the_parameter_s_domain_is_refused",
                   "test_choose_ssa_follows_the_event_budget"},
    "test_cli_spectrum": {"test_spectrum_command_bad_values_give_one_line_errors",
                          "test_dominant_peak_refines_between_bins"},
    "test_devices": {"test_the_setting_is_checked_and_normalised",
                     "test_pad_shard_and_unpad_keep_every_member",
                     "test_bad_device_counts_are_named", "test_process_options_go_together"},
    "test_coupled": {"test_conservative_transport_conserves_exactly_and_matches_eq12",
                     "test_paper_transport_is_eq12_as_printed_and_reports_its_drift",
                     "test_each_edge_is_owned_once_with_one_length",
                     "test_slow_scale_division_needs_the_fixed_volume"},
    "test_cli_dde": {"test_bad_values_give_one_line_errors", "test_help_documents_every_option",
                     "test_steps_that_cannot_be_right_are_refused"},
    "test_cli_hopf": {"test_hopf_command_bad_values"},
    "test_cli_stability": {"test_stability_command_bad_values"},
    "test_cli_tour": {"test_a_tiny_delay_is_refused_before_any_compilation",
                      "test_a_corrupt_checkpoint_is_refused_before_any_compilation",
                      "test_drawing_a_damaged_fields_file_is_a_one_line_error",
                      "test_a_bad_thread_setting_is_a_one_line_error_not_an_import_traceback"},
    "test_tissue_run": {"test_tissue_command_rejects_bad_values"},
    "test_ssa_checkpoint": {"test_unreadable_checkpoint_and_bad_interval_are_errors"},
    "test_fit": {"test_images_converge", "test_unidentifiable_sets_are_refused_by_name",
                 "test_bad_traces_are_refused", "test_fit_command_bad_input_is_one_line_exit_2"},
    "test_fit_tissue": {
        "test_mode_likelihood_is_the_multivariate_whittle_likelihood_of_all_cells",
        "test_alpha_is_refused_where_no_data_carry_it",
        "test_a_recorded_static_mesh_gives_the_lattice_neighbour_table"},
}
NOTEBOOK_MODULES = {"test_notebooks"}
INTEGRATION_FIXTURES = {"one_and_two_processes"}


def tier(item) -> str:
    """The tier of a collected test: "notebook", "unit" or "integration"."""
    module = item.module.__name__.rpartition(".")[2] if item.module else ""
    if module in NOTEBOOK_MODULES:
        return "notebook"
    if module in QUICK and not INTEGRATION_FIXTURES & set(item.fixturenames):
        names = QUICK[module]
        if names is ALL or item.name in names or getattr(item, "originalname", None) in names:
            return "unit"
    return "integration"


def pytest_collection_modifyitems(config, items):
    heavy = _heavy()
    for item in items:
        item.add_marker(tier(item))
        if item.nodeid in heavy:
            item.add_marker(pytest.mark.slow)
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="slow: run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


def _heavy() -> set[str]:
    """The node ids of tests/heavy.txt: tests too long for the default run, marked slow."""
    lines = (Path(__file__).with_name("heavy.txt").read_text().splitlines())
    return {line.strip() for line in lines if line.strip() and not line.startswith("#")}


def _every_core():
    """Give a child process every core of the machine: this test process is pinned to one
    (above, or by jaxtissue), and --processes refuses more processes than its cores."""
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, range(os.cpu_count() or 1))


@pytest.fixture
def one_and_two_processes(tmp_path):
    """Run ``jaxtissue ARGS`` side by side as one process and with ``--processes 2``, in fresh
    interpreters under the package's default threads; returns the two output folders."""
    root = Path(__file__).resolve().parents[1]

    def run(args):
        env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAXTISSUE_THREADS")}
        env["PYTHONPATH"] = str(root) + os.pathsep + env.get("PYTHONPATH", "")
        cmd = [sys.executable, "-m", "jaxtissue", *args]
        runs = {name: subprocess.Popen(cmd + extra + ["--out", str(tmp_path / name)], env=env,
                                       cwd=root, stdout=subprocess.PIPE,
                                       stderr=subprocess.PIPE, text=True,
                                       preexec_fn=_every_core)
                for name, extra in (("two", ["--processes", "2"]), ("one", []))}
        for p in runs.values():
            _, err = p.communicate(timeout=600)
            assert p.returncode == 0, err[-3000:]
        return tmp_path / "one", tmp_path / "two"

    return run
