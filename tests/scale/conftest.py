"""The scale tests' marker without pytest-xdist: ``-p no:xdist`` (one process) still collects them.

pytest-xdist registers ``xdist_group`` itself; without it ``--strict-markers``
(setup.cfg) would refuse the Ray tests' ``pytest.mark.xdist_group("ray")``.
"""


def pytest_configure(config):
    if not config.pluginmanager.hasplugin("xdist"):
        config.addinivalue_line("markers", "xdist_group(name): tests that share one xdist worker (--dist loadgroup)")
