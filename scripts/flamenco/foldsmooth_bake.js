// SPDX-License-Identifier: GPL-3.0-or-later
//
// FoldSmooth bake: a Flamenco 3 job type. Bakes FoldSmooth stacks to PC2 point caches, one
// task per chunk of frames (each on any Worker), then one task merging the chunks in frame
// order. Install: copy this file into the `scripts` folder next to the `flamenco-manager`
// executable and restart the Manager; the job type is then called "foldsmooth-bake".
// See docs/farm.md.

const JOB_TYPE = {
    label: "FoldSmooth Bake",
    description: "Bake FoldSmooth stacks to PC2 point caches in chunks of frames, then merge the chunks",
    settings: [
        { key: "frames", type: "string", required: true,
          eval: "f'{C.scene.frame_start}-{C.scene.frame_end}'",
          evalInfo: { showLinkButton: true, description: "Scene frame range" },
          description: "One frame range START-END to bake, e.g. '1-240' (a point cache has no gaps)" },
        { key: "chunk_size", type: "int32", default: 40, propargs: { min: 1 }, visible: "submission",
          description: "Frames baked by one task; each chunk also evaluates its pre-roll frames" },
        { key: "objects", type: "string", default: "", visible: "submission",
          description: "Stacks to bake, as source object names separated by commas (a comma in a name: \\,); empty bakes every stack in the file" },
        { key: "preroll", type: "int32", default: -1, propargs: { min: -1 }, visible: "submission",
          description: "Frames each chunk evaluates before its first so temporal stabilisation settles; -1 uses the bake script's default" },
        { key: "bake_output", type: "string", subtype: "dir_path", required: true, visible: "submission",
          eval: "bpy.path.abspath('//foldsmooth/' + bpy.path.display_name_from_filepath(bpy.data.filepath))",
          evalInfo: { showLinkButton: true, description: "foldsmooth/<blend file's name> next to the blend file, as a bake from the panel" },
          description: "Folder of the merged <output object>.pc2 caches; the chunks go to its chunks/ folder" },
        { key: "bake_script", type: "string", subtype: "file_path", required: true, visible: "submission",
          default: "{foldsmooth}/scripts/foldsmooth_bake.py",
          description: "scripts/foldsmooth_bake.py of a FoldSmooth checkout the Workers can read ({foldsmooth}: a Manager variable)" },

        // Set by the Flamenco add-on when submitting:
        { key: "blendfile", type: "string", required: true, visible: "web",
          description: "Path of the blend file to bake" },
    ],
};

function compileJob(job) {
    print("FoldSmooth bake job submitted");
    const settings = job.settings;
    const chunks = contiguousChunks(settings.frames, settings.chunk_size);
    const extra = bakeOptions(settings);

    const bakeTasks = [];
    const folders = [];
    for (const chunk of chunks) {
        const range = `${chunk.first}-${chunk.last}`;
        const folder = path.join(settings.bake_output, "chunks", range);
        const task = author.Task(`bake-${range}`, "blender");
        task.addCommand(author.Command("blender-render", {
            exe: "{blender}",
            exeArgs: "{blenderArgs}",
            argsBefore: ["-b"],
            blendfile: settings.blendfile,
            args: ["-P", settings.bake_script, "--", "--frames", range, "--output", folder].concat(extra),
        }));
        bakeTasks.push(task);
        folders.push(folder);
    }

    // The merge needs numpy only; the Worker's Blender has it, so no other Python is needed.
    const mergeTask = author.Task("merge", "blender");
    mergeTask.addCommand(author.Command("blender-render", {
        exe: "{blender}",
        exeArgs: "{blenderArgs}",
        argsBefore: ["-b", "--factory-startup"],
        blendfile: "",
        args: ["-P", settings.bake_script, "--", "--merge"].concat(folders, ["--output", settings.bake_output]),
    }));
    for (const task of bakeTasks) {
        mergeTask.addDependency(task);
        job.addTask(task);
    }
    job.addTask(mergeTask);
}

// The chunks of frameChunker() as {first, last}, refusing ranges with gaps: a chunk comes back
// as "1-4", "9,10" (two frames) or "47" (one), and a gap shows as "9,10,20,21" or as one chunk
// not starting right after the previous.
function contiguousChunks(frames, chunkSize) {
    const chunks = [];
    for (const chunk of frameChunker(frames, chunkSize)) {
        const numbers = [];
        for (const part of chunk.split(",")) {
            const ends = part.split("-").map(Number);
            for (let f = ends[0]; f <= ends[ends.length - 1]; f++) numbers.push(f);
        }
        const first = numbers[0];
        const last = numbers[numbers.length - 1];
        const previous = chunks.length ? chunks[chunks.length - 1].last : first - 1;
        if (last - first + 1 !== numbers.length || first !== previous + 1) {
            throw `FoldSmooth bakes one frame range START-END without gaps, not "${frames}"`;
        }
        chunks.push({ first: first, last: last });
    }
    return chunks;
}

// The options every chunk's bake repeats.
function bakeOptions(settings) {
    const options = [];
    // (a comma in a name is written "\\,": kept as it is for the bake script)
    const objects = `${settings.objects || ""}`.split(/(?<!\\),/).map((s) => s.trim()).filter((s) => s.length > 0);
    if (objects.length > 0) {
        options.push("--objects", objects.join(","));
    }
    if (settings.preroll >= 0) {
        options.push("--preroll", `${settings.preroll}`);
    }
    return options;
}
