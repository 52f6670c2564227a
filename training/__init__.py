"""training: the desk side of the project (PyTorch), by stage.

    data/         the two evaluation protocols, Social-GAN windows, the agents a model runs on, `sgnav data`
    models/       the PyTorch models: the shared LSTM backbone and its four predictors, the detector
    predictors/   training the learned predictors, their checkpoints, ADE/FDE evaluation (PyTorch or int8 runtime)
    detector/     the detector's rendered dataset, targets, training, AP on frames and on tracks
    groups/       the online group detector scored and fitted (`sgnav groups`)
    studies/      benches (GVO, predictors, fuzzing) and studies (the eth ceiling, synthetic scenes)
    cli           `sgnav` (dispatches every subcommand); train_cli (`sgnav train`) and eval_cli (`sgnav eval`) drive
                  both the predictors and the detector; readme_tables (`make readme`)
"""
