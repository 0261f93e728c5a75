% Load an ncs run directory in MATLAB (R2019b or newer: readtable, jsondecode).
%
%   run = load_run('runs/default-1');
%   plot(run.plant.t_s, run.plant.y_true0); xlabel('time (s)');
%   ylabel(sprintf('%s (%s)', run.outputs(1).name, run.outputs(1).unit));
%   run.summary.tracking(1).iae
%
% Every trace's first column t_s is seconds from the run's epoch (NaN before the node knew
% it), beside the raw reference-time nanoseconds (t_ns, deadline_ns, ...). Columns sized by
% the plant are numbered and labelled in the file (y_true0:x-position[mm]); here they are
% named by the part before the ':' (y_true0), the label kept as the variable's description;
% run.outputs and run.inputs give the name and unit of output/input i+1 (plant-stats.json).
% summary.json's keys are kebab-case; jsondecode turns them into valid field names
% (max-abs-error -> max_abs_error).
function run = load_run(dir)
    opts = {'VariableNamingRule', 'preserve', 'TextType', 'string'};
    run.summary = read_json(fullfile(dir, 'summary.json'));
    stats = read_json(fullfile(dir, 'plant-stats.json'));
    run.outputs = struct('name', {}, 'unit', {});
    run.inputs = struct('name', {}, 'unit', {});
    if isfield(stats, 'outputs'); run.outputs = stats.outputs; end
    if isfield(stats, 'inputs'); run.inputs = stats.inputs; end
    traces = {'plant', 'plant-trace'; 'controller', 'controller-trace'; ...
              'sensor', 'sensor-trace'; 'actuator', 'actuator-trace'; ...
              'events', 'actuator-events'; 'network', 'network-trace'};
    for i = 1:size(traces, 1)
        file = fullfile(dir, [traces{i, 2} '.csv']);
        if isfile(file) && dir_bytes(file) > 0
            t = readtable(file, opts{:});
            names = t.Properties.VariableNames;
            t.Properties.VariableDescriptions = names;
            t.Properties.VariableNames = regexprep(names, ':.*$', '');
            run.(traces{i, 1}) = t;
        end
    end
end

function value = read_json(file)
    value = struct();
    if isfile(file)
        value = jsondecode(fileread(file));
    end
end

function n = dir_bytes(file)
    d = dir(file);
    n = d.bytes;
end
