// A small stand-in for Flamenco 3's job-compiler environment (the Manager runs job types in
// goja with these globals): `author.Task(name, type)`, `author.Command(name, parameters)`,
// `task.addCommand`, `task.addDependency`, `job.addTask`, `job.settings`, `frameChunker`,
// `path` and `print`. It records the tasks the job type authors and prints them as JSON.
// frameChunker follows the Manager's Go code (internal/manager/job_compilers/js_globals.go:
// explode "1-10,20..25,40" into sorted unique frames, cut every chunkSize frames, merge each
// chunk back as "a-b", "a,b" for two frames, "a" for one).
//
//   node stub_author.js JOB_TYPE.js '{"setting": value, ...}'   -> {"jobType": ..., "tasks": [...]}
//   node stub_author.js --chunk "1-10,20-25" 4                   -> ["1-4", ...]
// Errors thrown by the job type (or by these functions) print {"error": "..."} and exit 1.

"use strict";
const fs = require("fs");
const posixPath = require("path").posix;
const vm = require("vm");
const crypto = require("crypto");

function invalidRange(range, message) {
    return new Error(`invalid range "${range}": ${message}`);
}

// Go's strconv.ParseInt(strings.TrimSpace(s), 10, 64).
function parseFrame(text, range, part) {
    const trimmed = text.trim();
    if (!/^[+-]?\d+$/.test(trimmed)) throw invalidRange(range, `${part} (strconv.ParseInt: parsing "${trimmed}": invalid syntax)`);
    return parseInt(trimmed, 10);
}

function frameRangeExplode(frameRange) {
    const frames = new Set();
    const regular = frameRange.split("..").join("-");
    for (const part of regular.split(",")) {
        const startEnd = part.split("-");
        if (startEnd.length === 1) {
            frames.add(parseFrame(startEnd[0], regular, part));
        } else if (startEnd.length === 2) {
            const start = parseFrame(startEnd[0], regular, part);
            const end = parseFrame(startEnd[1], regular, part);
            for (let f = start; f <= end; f++) frames.add(f);
        } else {
            throw invalidRange(regular, part);
        }
    }
    return Array.from(frames).sort((a, b) => a - b);
}

function frameRangeMerge(frames) {
    const ranges = [];
    const append = (from, to) => {
        if (from === to) ranges.push(`${from}`);
        else if (from + 1 === to) ranges.push(`${from}`, `${to}`);
        else ranges.push(`${from}-${to}`);
    };
    let start = frames[0];
    let prev = frames[0];
    for (const f of frames) {
        if (f > prev + 1) {
            append(start, prev);
            start = f;
        }
        prev = f;
    }
    append(start, frames[frames.length - 1]);
    return ranges.join(",");
}

function frameChunker(frameRange, chunkSize) {
    frameRange = `${frameRange}`.trim();
    if (frameRange.length === 0) throw invalidRange(frameRange, "empty range");
    chunkSize = Math.trunc(chunkSize); // goja converts the JS number to a Go int
    if (!(chunkSize >= 1)) throw new Error(`invalid chunk size, must be positive number: ${chunkSize}`);
    const frames = frameRangeExplode(frameRange);
    if (frames.length === 0) throw invalidRange(frameRange, "empty range");
    const chunks = [];
    for (let i = 0; i < frames.length; i += chunkSize) chunks.push(frameRangeMerge(frames.slice(i, i + chunkSize)));
    return chunks;
}

class Task {
    constructor(name, type) {
        this.uuid = crypto.randomUUID();
        this.name = name;
        this.type = type;
        this.commands = [];
        this.dependencies = [];
    }
    addCommand(command) {
        if (!(command instanceof Command)) throw new Error("task.addCommand() takes an author.Command()");
        this.commands.push(command);
    }
    addDependency(task) {
        if (!(task instanceof Task)) throw new Error("task.addDependency() takes an author.Task()");
        this.dependencies.push(task);
    }
}

class Command {
    constructor(name, parameters, totalStepCount) {
        this.name = name;
        this.parameters = JSON.parse(JSON.stringify(parameters)); // what the Manager stores and sends
        this.totalStepCount = totalStepCount || 0;
    }
}

const author = {
    Task(name, type) {
        name = `${name}`.trim();
        type = `${type}`.trim();
        if (!name) throw new Error("author.Task(name, type): name is required");
        if (!type) throw new Error("author.Task(name, type): type is required");
        return new Task(name, type);
    },
    Command(name, parameters, totalStepCount) {
        return new Command(name, parameters, totalStepCount);
    },
};

const flamencoPath = {
    basename: posixPath.basename,
    dirname: posixPath.dirname,
    join: posixPath.join,
    stem: (p) => posixPath.basename(p, posixPath.extname(p)),
};

function loadJobType(file) {
    const context = vm.createContext({ author, frameChunker, path: flamencoPath, print: (...a) => console.error(...a) });
    vm.runInContext(fs.readFileSync(file, "utf8"), context, { filename: file });
    const jobType = vm.runInContext("typeof JOB_TYPE === 'undefined' ? undefined : JOB_TYPE", context);
    const compileJob = vm.runInContext("typeof compileJob === 'function' ? compileJob : undefined", context);
    if (!jobType) throw new Error(`${file} does not define a JOB_TYPE object`);
    if (!compileJob) throw new Error(`${file} does not define a compileJob(job) function`);
    return { jobType, compileJob };
}

// The submitter (Flamenco's Blender add-on) sends every setting, filled with its default.
function submittedSettings(jobType, given) {
    const settings = {};
    for (const s of jobType.settings) {
        if (s.key in given) settings[s.key] = given[s.key];
        else if ("default" in s) settings[s.key] = s.default;
        else if (s.required) throw new Error(`required setting ${s.key} is missing`);
    }
    return settings;
}

function compile(file, given) {
    const { jobType, compileJob } = loadJobType(file);
    const tasks = [];
    const job = { settings: submittedSettings(jobType, given), addTask: (task) => tasks.push(task) };
    compileJob(job);
    const added = new Set(tasks.map((t) => t.uuid));
    for (const t of tasks) {
        for (const d of t.dependencies) {
            if (!added.has(d.uuid)) throw new Error(`task ${t.name} depends on ${d.name}, which is not in the job`);
        }
    }
    return {
        jobType,
        settings: job.settings,
        tasks: tasks.map((t) => ({
            uuid: t.uuid, name: t.name, type: t.type,
            commands: t.commands.map((c) => ({ name: c.name, parameters: c.parameters })),
            dependencies: t.dependencies.map((d) => d.uuid),
        })),
    };
}

function main(argv) {
    try {
        const result = argv[0] === "--chunk" ? frameChunker(argv[1], Number(argv[2])) : compile(argv[0], JSON.parse(argv[1]));
        process.stdout.write(JSON.stringify(result));
    } catch (e) {
        process.stdout.write(JSON.stringify({ error: e instanceof Error ? e.message : `${e}` }));
        process.exitCode = 1;
    }
}

main(process.argv.slice(2));
