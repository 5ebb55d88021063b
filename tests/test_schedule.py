import pytest

from navlab.pretrain.schedule import training_length


def test_fractional_epochs_become_steps():
    assert training_length(0.25, -1, 1000) == (1, 250)
    assert training_length(1.5, -1, 10) == (2, 15)
    assert training_length(0.001, -1, 10) == (1, 1)  # never zero steps
    assert training_length(0.5, 300, 1000) == (1, 300)  # max_steps still caps


def test_whole_and_unbounded_epochs_pass_through():
    assert training_length(3, -1, 10) == (3, -1)
    assert training_length(2.0, 7, 10) == (2, 7)
    assert training_length(-1, 50, 10) == (-1, 50)
    assert training_length(None, 50, 10) == (-1, 50)


def test_bad_lengths_name_the_key():
    with pytest.raises(ValueError, match="trainer.max_epochs"):
        training_length(0, -1, 10)
    with pytest.raises(ValueError, match="batches_per_epoch"):
        training_length(1, -1, 0)
