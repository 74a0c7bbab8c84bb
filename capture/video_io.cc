#include "capture/video_io.h"

extern "C" {
#include <libavcodec/avcodec.h>
#include <libavformat/avformat.h>
#include <libavutil/crc.h>
#include <libavutil/imgutils.h>
#include <libavutil/opt.h>
#include <libswscale/swscale.h>
}

#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "core/error.h"

namespace handrig {

namespace fs = std::filesystem;

namespace {

std::string AvError(int rc) {
  char buf[AV_ERROR_MAX_STRING_SIZE] = {0};
  av_strerror(rc, buf, sizeof(buf));
  return buf;
}

// The Matroska stream tag that says whether the footage was gray or colour before encoding (MJPEG stores
// both as YUV, so the reader needs it to give back the channels the writer was given).
constexpr const char* kChannelsTag = "HANDRIG_CHANNELS";

}  // namespace

void VideoWriterOptions::Check() const {
  if (codec != "ffv1" && codec != "mjpeg" && codec != "raw")
    ThrowInput("codec: '{}' is not one of ffv1, mjpeg, raw", codec);
  if (!(fps > 0) || fps > 10000) ThrowInput("fps: {} must be in (0, 10000]", fps);
  if (width <= 0 || height <= 0) ThrowInput("width/height: {}x{} must be positive", width, height);
  if (codec == "mjpeg" && (width % 2 || height % 2))
    ThrowInput("width/height: {}x{} must be even for mjpeg (4:2:0 chroma)", width, height);
  if (channels != 1 && channels != 3) ThrowInput("channels: {} must be 1 (gray) or 3 (BGR)", channels);
  if (mjpeg_quality < 1 || mjpeg_quality > 100) ThrowInput("mjpeg_quality: {} must be in 1..100", mjpeg_quality);
  if (ffv1_level != 1 && ffv1_level != 3) ThrowInput("ffv1_level: {} must be 1 or 3", ffv1_level);
  if (ffv1_slices < 1 || ffv1_slices > 64) ThrowInput("ffv1_slices: {} must be within 1..64", ffv1_slices);
  // libav's FFV1 cuts a frame into h x v slices with v <= h < 2v (1, 4, 6, 9, 12, 16, 20, ...) and refuses
  // other counts.
  bool grid = false;
  for (int v = 1; v * v <= ffv1_slices; ++v)
    grid = grid || (ffv1_slices % v == 0 && ffv1_slices / v >= v && ffv1_slices / v < 2 * v);
  if (!grid) ThrowInput("ffv1_slices: {} is not h x v slices with v <= h < 2v (1, 4, 6, 9, 12, 16, ...)", ffv1_slices);
  if (ffv1_level == 1 && ffv1_slices != 1) ThrowInput("ffv1_slices: {} needs ffv1_level 3", ffv1_slices);
  if (ffv1_coder != "rice" && ffv1_coder != "range") ThrowInput("ffv1_coder: '{}' is not rice or range", ffv1_coder);
  if (ffv1_context != 0 && ffv1_context != 1) ThrowInput("ffv1_context: {} must be 0 or 1", ffv1_context);
}

// ---------------------------------------------------------------------------------------------------------
// Writer

struct VideoWriter::Impl {
  fs::path path;
  VideoWriterOptions options;
  int64_t frames = 0;
  int64_t bytes = 0;
  bool closed = false;
  // raw
  int fd = -1;
  // libav
  AVFormatContext* format = nullptr;
  AVCodecContext* codec = nullptr;
  AVStream* stream = nullptr;
  AVFrame* frame = nullptr;   // the encoder's input where the image is converted (colour, mjpeg)
  AVFrame* shared = nullptr;  // FFV1 gray: a frame that shares the image's pixels (no copy)
  AVPacket* packet = nullptr;
  SwsContext* sws = nullptr;

  [[noreturn]] void Fail(const std::string& what, int rc) {
    ThrowInput("{}: {}: {}", path.string(), what, AvError(rc));
  }

  void OpenLibav() {
    int rc = avformat_alloc_output_context2(&format, nullptr, "matroska", path.c_str());
    if (rc < 0 || !format) Fail("cannot create the Matroska muxer", rc);
    // Same frames, same bytes: no random segment UIDs, no encoder version strings, no creation time.
    format->flags |= AVFMT_FLAG_BITEXACT | AVFMT_FLAG_FLUSH_PACKETS;
    const bool ffv1 = options.codec == "ffv1";
    const AVCodec* encoder = avcodec_find_encoder(ffv1 ? AV_CODEC_ID_FFV1 : AV_CODEC_ID_MJPEG);
    if (!encoder) ThrowInput("{}: libav has no {} encoder", path.string(), options.codec);
    stream = avformat_new_stream(format, nullptr);
    codec = avcodec_alloc_context3(encoder);
    if (!stream || !codec) ThrowBug("out of memory allocating libav contexts");
    codec->width = options.width;
    codec->height = options.height;
    codec->time_base = av_inv_q(av_d2q(options.fps, 1000000));
    codec->framerate = av_d2q(options.fps, 1000000);
    codec->flags |= AV_CODEC_FLAG_BITEXACT;
    codec->thread_count = 1;  // one encoder per camera: the recorder parallelises across cameras
    codec->gop_size = 1;
    AVDictionary* codec_opts = nullptr;
    if (ffv1) {
      codec->pix_fmt = options.channels == 1 ? AV_PIX_FMT_GRAY8 : AV_PIX_FMT_0RGB32;  // 0RGB32 = bgr0 in memory
      codec->level = options.ffv1_level;
      if (options.ffv1_level >= 3) {
        // libav's FFV1 splits frames wider than 352 or taller than 288 into at least 2 x 2 slices and refuses
        // fewer ("Unsupported number 1 of slices"): ask for the smallest count it accepts there.
        const bool large = options.width > 352 || options.height > 288;
        codec->slices = large ? std::max(options.ffv1_slices, 4) : options.ffv1_slices;
        av_dict_set(&codec_opts, "slicecrc", options.ffv1_slicecrc ? "1" : "0", 0);
      }
      av_dict_set(&codec_opts, "context", options.ffv1_context ? "1" : "0", 0);
      av_dict_set(&codec_opts, "coder", options.ffv1_coder == "range" ? "range_def" : "rice", 0);
    } else {
      codec->pix_fmt = AV_PIX_FMT_YUVJ420P;
      codec->flags |= AV_CODEC_FLAG_QSCALE;
      const int qscale = 2 + (100 - options.mjpeg_quality) * 29 / 99;
      codec->global_quality = FF_QP2LAMBDA * qscale;
      codec->color_range = AVCOL_RANGE_JPEG;
      sws = sws_getContext(options.width, options.height, options.channels == 1 ? AV_PIX_FMT_GRAY8 : AV_PIX_FMT_BGR24,
                           options.width, options.height, AV_PIX_FMT_YUVJ420P,
                           SWS_BICUBIC | SWS_ACCURATE_RND | SWS_BITEXACT, nullptr, nullptr, nullptr);
      if (!sws) ThrowInput("{}: cannot set up the colour conversion for mjpeg", path.string());
    }
    if (format->oformat->flags & AVFMT_GLOBALHEADER) codec->flags |= AV_CODEC_FLAG_GLOBAL_HEADER;
    rc = avcodec_open2(codec, encoder, &codec_opts);
    av_dict_free(&codec_opts);
    if (rc < 0) Fail("cannot open the " + options.codec + " encoder", rc);
    rc = avcodec_parameters_from_context(stream->codecpar, codec);
    if (rc < 0) Fail("cannot set stream parameters", rc);
    stream->time_base = codec->time_base;
    av_dict_set(&stream->metadata, kChannelsTag, std::to_string(options.channels).c_str(), 0);
    rc = avio_open(&format->pb, path.c_str(), AVIO_FLAG_WRITE);
    if (rc < 0) Fail("cannot open for writing", rc);
    AVDictionary* mux_opts = nullptr;
    // Short clusters bound what a crash (kill -9) can cost: at most the last second of a segment.
    av_dict_set(&mux_opts, "cluster_time_limit", "1000", 0);
    av_dict_set(&mux_opts, "cluster_size_limit", "4194304", 0);
    rc = avformat_write_header(format, &mux_opts);
    av_dict_free(&mux_opts);
    if (rc < 0) Fail("cannot write the Matroska header", rc);
    frame = av_frame_alloc();
    shared = av_frame_alloc();
    packet = av_packet_alloc();
    if (!frame || !shared || !packet) ThrowBug("out of memory allocating libav frames");
    frame->format = codec->pix_fmt;
    frame->width = options.width;
    frame->height = options.height;
    rc = av_frame_get_buffer(frame, 0);
    if (rc < 0) Fail("cannot allocate a frame", rc);
  }

  void Drain(AVFrame* input) {
    const bool flush = input == nullptr;
    int rc = avcodec_send_frame(codec, input);
    if (rc < 0 && !(flush && rc == AVERROR_EOF)) Fail("encoder rejected frame " + std::to_string(frames), rc);
    while (true) {
      rc = avcodec_receive_packet(codec, packet);
      if (rc == AVERROR(EAGAIN) || rc == AVERROR_EOF) break;
      if (rc < 0) Fail("encoding failed", rc);
      av_packet_rescale_ts(packet, codec->time_base, stream->time_base);
      packet->stream_index = stream->index;
      rc = av_write_frame(format, packet);
      av_packet_unref(packet);
      if (rc < 0) Fail("write failed (disk full?)", rc);
      if (format->pb->error < 0) Fail("write failed (disk full?)", format->pb->error);
    }
  }

  void WriteLibav(const cv::Mat& image) {
    if (options.codec == "ffv1" && options.channels == 1 && image.u) {
      // Gray FFV1 encodes straight from the image: the frame holds a reference to its pixels (the encoder
      // only reads them), released when libav lets go of the frame.
      auto* holder = new cv::Mat(image);
      AVBufferRef* buffer = av_buffer_create(
          holder->data, static_cast<size_t>(holder->step[0]) * (holder->rows - 1) + holder->cols * holder->elemSize(),
          [](void* opaque, uint8_t*) { delete static_cast<cv::Mat*>(opaque); }, holder, AV_BUFFER_FLAG_READONLY);
      if (!buffer) {
        delete holder;
        ThrowBug("out of memory wrapping a frame");
      }
      shared->buf[0] = buffer;
      shared->data[0] = holder->data;
      shared->linesize[0] = static_cast<int>(holder->step[0]);
      shared->format = codec->pix_fmt;
      shared->width = options.width;
      shared->height = options.height;
      shared->pts = frames;
      try {
        Drain(shared);
      } catch (...) {
        av_frame_unref(shared);
        throw;
      }
      av_frame_unref(shared);
      return;
    }
    int rc = av_frame_make_writable(frame);
    if (rc < 0) Fail("frame buffer not writable", rc);
    if (options.codec == "ffv1") {
      if (options.channels == 1) {
        for (int y = 0; y < options.height; ++y)
          std::memcpy(frame->data[0] + y * frame->linesize[0], image.ptr(y), options.width);
      } else {
        // bgr0 in memory; the fourth byte is padding FFV1 does not store.
        cv::Mat bgr0(options.height, options.width, CV_8UC4, frame->data[0], frame->linesize[0]);
        cv::cvtColor(image, bgr0, cv::COLOR_BGR2BGRA);
      }
    } else {
      const uint8_t* src[1] = {image.data};
      const int stride[1] = {static_cast<int>(image.step[0])};
      sws_scale(sws, src, stride, 0, options.height, frame->data, frame->linesize);
    }
    frame->pts = frames;
    Drain(frame);
  }

  void Release() {
    if (fd >= 0) ::close(fd);
    fd = -1;
    if (format && format->pb) avio_closep(&format->pb);
    if (format) avformat_free_context(format);
    format = nullptr;
    avcodec_free_context(&codec);
    av_frame_free(&frame);
    av_frame_free(&shared);
    av_packet_free(&packet);
    if (sws) sws_freeContext(sws);
    sws = nullptr;
  }
};

VideoWriter::VideoWriter(const fs::path& path, const VideoWriterOptions& options) : impl_(std::make_unique<Impl>()) {
  try {
    options.Check();
  } catch (const InputError& e) {
    ThrowInput("{}: {}", path.string(), e.what());
  }
  impl_->path = path;
  impl_->options = options;
  try {
    if (options.codec == "raw") {
      impl_->fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
      if (impl_->fd < 0) ThrowInput("{}: cannot open for writing: {}", path.string(), std::strerror(errno));
    } else {
      impl_->OpenLibav();
    }
  } catch (...) {
    impl_->Release();
    throw;
  }
}

VideoWriter::~VideoWriter() {
  try {
    Close();
  } catch (const std::exception&) {
    // Destructors must not throw; a caller that wants the error calls Close().
  }
  impl_->Release();
}

void VideoWriter::Write(const cv::Mat& image) {
  auto& o = impl_->options;
  if (impl_->closed) ThrowBug("VideoWriter::Write after Close: " + impl_->path.string());
  if (image.cols != o.width || image.rows != o.height || image.type() != (o.channels == 1 ? CV_8UC1 : CV_8UC3))
    ThrowInput("{}: frame {} is {}x{} with {} channels (type {}), the file is {}x{} with {}", impl_->path.string(),
               impl_->frames, image.cols, image.rows, image.channels(), image.type(), o.width, o.height, o.channels);
  if (o.codec == "raw") {
    // One write(2) per frame, straight from the image (no stdio buffer): a crash loses at most the frame in
    // flight, the OS keeps what was written.
    const size_t row = static_cast<size_t>(o.width) * o.channels;
    const cv::Mat packed = image.isContinuous() ? image : image.clone();
    const uint8_t* data = packed.data;
    size_t left = row * o.height;
    while (left > 0) {
      const ssize_t n = ::write(impl_->fd, data, left);
      if (n < 0 && errno == EINTR) continue;
      if (n <= 0)
        ThrowInput("{}: write failed at frame {}: {}", impl_->path.string(), impl_->frames,
                   n < 0 ? std::strerror(errno) : "no progress");
      data += n;
      left -= static_cast<size_t>(n);
    }
    impl_->bytes += static_cast<int64_t>(row) * o.height;
  } else {
    impl_->WriteLibav(image);
    impl_->bytes = avio_tell(impl_->format->pb);
  }
  ++impl_->frames;
}

void VideoWriter::Close() {
  if (impl_->closed) return;
  impl_->closed = true;
  if (impl_->fd >= 0) {
    const bool bad = ::close(impl_->fd) != 0;
    impl_->fd = -1;
    if (bad) ThrowInput("{}: close failed: {}", impl_->path.string(), std::strerror(errno));
    return;
  }
  if (!impl_->format) return;
  impl_->Drain(nullptr);
  const int rc = av_write_trailer(impl_->format);
  if (rc < 0) impl_->Fail("cannot finalise the Matroska file", rc);
  impl_->bytes = avio_tell(impl_->format->pb);
  if (impl_->format->pb->error < 0) impl_->Fail("write failed (disk full?)", impl_->format->pb->error);
  avio_closep(&impl_->format->pb);
}

int64_t VideoWriter::frames_written() const { return impl_->frames; }
int64_t VideoWriter::bytes_written() const { return impl_->bytes; }
const fs::path& VideoWriter::path() const { return impl_->path; }

// ---------------------------------------------------------------------------------------------------------
// Reader

struct VideoReader::Impl {
  fs::path path;
  int width = 0, height = 0, channels = 1;
  int decode_threads = 1;
  // raw
  std::ifstream raw;
  // libav
  AVFormatContext* format = nullptr;
  AVCodecContext* codec = nullptr;
  AVFrame* frame = nullptr;
  AVPacket* packet = nullptr;
  SwsContext* sws = nullptr;
  int stream_index = -1;
  bool demux_done = false;
  bool finished = false;
  // Positions. `next_read`: what the next Read gives; `demux_next`: the position of the packet the demuxer
  // gives next (-1: unknown, after a scan or a failed seek). Read decodes in stream order until the first
  // ReadAt or index scan (`sequential`), then through ReadAt(next_read).
  int64_t next_read = 0;
  int64_t demux_next = 0;
  bool sequential = true;
  // The packet index: the timestamp of every frame in stream order (intra-only: each one a key frame).
  bool indexed = false;
  std::vector<int64_t> index_ts;
  int64_t raw_frame_bytes = 0;
  int64_t packets_read = 0;
  int64_t frames_decoded = 0;

  ~Impl() {
    avcodec_free_context(&codec);
    if (format) avformat_close_input(&format);
    av_frame_free(&frame);
    av_packet_free(&packet);
    if (sws) sws_freeContext(sws);
  }

  void OpenLibav() {
    int rc = avformat_open_input(&format, path.c_str(), nullptr, nullptr);
    if (rc < 0) ThrowInput("{}: cannot open video: {}", path.string(), AvError(rc));
    rc = avformat_find_stream_info(format, nullptr);
    if (rc < 0) ThrowInput("{}: cannot read stream info: {}", path.string(), AvError(rc));
    const AVCodec* decoder = nullptr;
    stream_index = av_find_best_stream(format, AVMEDIA_TYPE_VIDEO, -1, -1, &decoder, 0);
    if (stream_index < 0 || !decoder) ThrowInput("{}: no decodable video stream", path.string());
    const AVStream* stream = format->streams[stream_index];
    codec = avcodec_alloc_context3(decoder);
    if (!codec) ThrowBug("out of memory allocating a decoder");
    avcodec_parameters_to_context(codec, stream->codecpar);
    // Slice threads decode one frame's slices at once (a jump decodes one frame per view: frame threads,
    // which pipeline consecutive frames, would only add latency there).
    codec->thread_type = FF_THREAD_SLICE;
    codec->thread_count = decoder->id == AV_CODEC_ID_FFV1 ? decode_threads : 1;
    if (decoder->id != AV_CODEC_ID_FFV1) ffv1_crcs = 0;
    rc = avcodec_open2(codec, decoder, nullptr);
    if (rc < 0) ThrowInput("{}: cannot open the decoder: {}", path.string(), AvError(rc));
    width = codec->width;
    height = codec->height;
    if (width <= 0 || height <= 0) ThrowInput("{}: video has no frame size", path.string());
    const AVDictionaryEntry* tag = av_dict_get(stream->metadata, kChannelsTag, nullptr, 0);
    if (tag) {
      channels = std::atoi(tag->value) == 3 ? 3 : 1;
    } else {
      channels = (codec->pix_fmt == AV_PIX_FMT_GRAY8) ? 1 : 3;
    }
    frame = av_frame_alloc();
    packet = av_packet_alloc();
  }

  // Converts the decoded frame into `out`; false when the frame is not the expected size.
  bool Convert(cv::Mat* out) {
    if (frame->width != width || frame->height != height) return false;
    const auto fmt = static_cast<AVPixelFormat>(frame->format);
    out->create(height, width, channels == 1 ? CV_8UC1 : CV_8UC3);
    if (channels == 1 && (fmt == AV_PIX_FMT_GRAY8 || fmt == AV_PIX_FMT_YUVJ420P || fmt == AV_PIX_FMT_YUV420P ||
                          fmt == AV_PIX_FMT_YUVJ444P || fmt == AV_PIX_FMT_YUVJ422P)) {
      for (int y = 0; y < height; ++y) std::memcpy(out->ptr(y), frame->data[0] + y * frame->linesize[0], width);
      return true;
    }
    if (channels == 3 && (fmt == AV_PIX_FMT_0RGB32 || fmt == AV_PIX_FMT_RGB32)) {
      // B, G, R, padding in memory: dropping the padding is OpenCV's (vectorised) BGRA to BGR.
      const cv::Mat bgr0(height, width, CV_8UC4, frame->data[0], static_cast<size_t>(frame->linesize[0]));
      cv::cvtColor(bgr0, *out, cv::COLOR_BGRA2BGR);
      return true;
    }
    const AVPixelFormat want = channels == 1 ? AV_PIX_FMT_GRAY8 : AV_PIX_FMT_BGR24;
    sws = sws_getCachedContext(sws, width, height, fmt, width, height, want, SWS_BICUBIC | SWS_ACCURATE_RND, nullptr,
                               nullptr, nullptr);
    if (!sws) ThrowInput("{}: cannot convert pixel format {}", path.string(), av_get_pix_fmt_name(fmt));
    uint8_t* dst[1] = {out->data};
    const int stride[1] = {static_cast<int>(out->step[0])};
    sws_scale(sws, frame->data, frame->linesize, 0, height, dst, stride);
    return true;
  }

  // FFV1 level 3 with slice CRCs: each slice ends in a 24-bit size, a byte of error status and a CRC-32 that
  // makes the slice's CRC zero. libav 5.1 logs a mismatch but conceals the slice from the previous frame
  // and hands the frame back as good; the reader checks the chain itself. -1: not known yet (no packet has
  // passed), 1: the file's frames carry CRCs, 0: not FFV1.
  int ffv1_crcs = -1;

  static bool SliceCrcsHold(const uint8_t* data, int size) {
    const AVCRC* table = av_crc_get_table(AV_CRC_32_IEEE);
    int end = size;
    while (end > 0) {
      if (end < 8) return false;
      const int v = ((data[end - 8] << 16) | (data[end - 7] << 8) | data[end - 6]) + 8;
      if (v > end) return false;
      if (av_crc(table, 0, data + end - v, static_cast<size_t>(v)) != 0) return false;
      end -= v;
    }
    return true;
  }

  // False when the packet is known to be damaged.
  bool PacketSound(const AVPacket* p) {
    if (ffv1_crcs == 0) return true;
    const bool holds = SliceCrcsHold(p->data, p->size);
    if (holds) ffv1_crcs = 1;
    return holds || ffv1_crcs < 0;
  }

  static int64_t TimestampOf(const AVPacket* p) { return p->pts != AV_NOPTS_VALUE ? p->pts : p->dts; }

  // Position of a packet by its timestamp; -1 when the index has none.
  int64_t PositionOf(int64_t ts) const {
    const auto it = std::lower_bound(index_ts.begin(), index_ts.end(), ts);
    return it != index_ts.end() && *it == ts ? it - index_ts.begin() : -1;
  }

  bool Seek(int64_t ts) {
    avcodec_flush_buffers(codec);
    demux_done = finished = false;
    demux_next = -1;
    if (av_seek_frame(format, stream_index, ts, AVSEEK_FLAG_BACKWARD) >= 0) return true;
    return avformat_seek_file(format, stream_index, INT64_MIN, ts, ts, 0) >= 0;
  }

  // The next packet of the video stream into `packet`; false at the end or at damage.
  bool NextPacket() {
    while (true) {
      if (av_read_frame(format, packet) < 0) return false;
      if (packet->stream_index == stream_index) {
        ++packets_read;
        if (packet->flags & AV_PKT_FLAG_CORRUPT) {
          av_packet_unref(packet);
          return false;
        }
        return true;
      }
      av_packet_unref(packet);
    }
  }

  // Builds the index once: the demuxer's entries (the Matroska cues of a finished file; a crashed file has
  // none, only what probing read), extended by reading packets, without decoding, from the last entry on. A
  // finished file thus reads one cluster, a recovered one every packet once. In a file without cues the last
  // frame is decoded once and dropped when it does not decode (the file was cut inside its packet).
  void BuildIndex() {
    if (indexed) return;
    indexed = true;
    sequential = false;
    AVStream* stream = format->streams[stream_index];
    const int64_t start = stream->start_time != AV_NOPTS_VALUE ? stream->start_time : 0;
    const int probed = avformat_index_get_entries_count(stream);  // what probing and reading added
    Seek(start);  // also makes the Matroska demuxer read cues it deferred
    const int entries = avformat_index_get_entries_count(stream);
    for (int i = 0; i < entries; ++i) {
      const AVIndexEntry* e = avformat_index_get_entry(stream, i);
      if (e && (e->flags & AVINDEX_KEYFRAME) && (index_ts.empty() || e->timestamp > index_ts.back()))
        index_ts.push_back(e->timestamp);
    }
    if (!index_ts.empty())
      Seek(index_ts.back());
    else
      Seek(start);
    const size_t from_entries = index_ts.size();
    while (NextPacket()) {
      const int64_t ts = TimestampOf(packet);
      av_packet_unref(packet);
      if (ts == AV_NOPTS_VALUE) break;
      if (index_ts.empty() || ts > index_ts.back()) index_ts.push_back(ts);
    }
    demux_next = -1;
    // Cues are written when the file is finished, so a file with cues and nothing after them is complete;
    // any other may end inside a packet.
    const bool complete = entries > probed && index_ts.size() == from_entries;
    for (int tries = 0; tries < 3 && !complete && !index_ts.empty(); ++tries) {
      cv::Mat probe;
      if (DecodeAt(static_cast<int64_t>(index_ts.size()) - 1, &probe)) break;
      index_ts.pop_back();
    }
  }

  // Decodes the one packet of `position` (index built). Intra-only: no frame before it is decoded.
  bool DecodeAt(int64_t position, cv::Mat* out) {
    const int64_t ts = index_ts[position];
    for (int attempt = 0; attempt < 2; ++attempt) {
      if (demux_next != position) {
        // The first attempt seeks backward to the entry at or before the frame; should the demuxer land
        // past it, the second starts from the first frame.
        if (!Seek(attempt == 0 ? ts : index_ts.front())) return false;
      }
      while (NextPacket()) {
        const int64_t got = TimestampOf(packet);
        if (got < ts) {
          av_packet_unref(packet);
          const int64_t p = PositionOf(got);
          demux_next = p >= 0 ? p + 1 : -1;
          continue;
        }
        if (got > ts) {
          av_packet_unref(packet);
          demux_next = -1;
          break;
        }
        demux_next = position + 1;
        if (!PacketSound(packet)) {
          av_packet_unref(packet);
          return false;
        }
        int rc = avcodec_send_packet(codec, packet);
        av_packet_unref(packet);
        if (rc < 0) return false;
        rc = avcodec_receive_frame(codec, frame);
        if (rc < 0) return false;
        ++frames_decoded;
        const bool damaged = frame->decode_error_flags || (frame->flags & AV_FRAME_FLAG_CORRUPT);
        const bool ok = !damaged && Convert(out);
        av_frame_unref(frame);
        return ok;
      }
      demux_next = -1;
    }
    return false;
  }

  bool ReadLibavAt(int64_t position, cv::Mat* out) {
    BuildIndex();
    if (position < 0 || position >= static_cast<int64_t>(index_ts.size())) return false;
    cv::Mat image;
    if (!DecodeAt(position, &image)) return false;
    *out = image;
    next_read = position + 1;
    return true;
  }

  bool ReadLibav(cv::Mat* out) {
    if (!sequential) return ReadLibavAt(next_read, out);
    while (!finished) {
      int rc = avcodec_receive_frame(codec, frame);
      if (rc == 0) {
        ++frames_decoded;
        // A frame the decoder flags as damaged (a truncated last packet) ends the file: never show it.
        if (frame->decode_error_flags || (frame->flags & AV_FRAME_FLAG_CORRUPT)) {
          finished = true;
          return false;
        }
        const bool ok = Convert(out);
        av_frame_unref(frame);
        if (!ok) {
          finished = true;
          return false;
        }
        ++next_read;
        return true;
      }
      if (rc == AVERROR_EOF) {
        finished = true;
        return false;
      }
      if (rc != AVERROR(EAGAIN)) {  // a damaged packet: the file ends here
        finished = true;
        return false;
      }
      if (demux_done) {
        finished = true;
        return false;
      }
      rc = av_read_frame(format, packet);
      if (rc < 0) {  // end of file, or a truncated cluster after a crash
        demux_done = true;
        avcodec_send_packet(codec, nullptr);
        continue;
      }
      if (packet->stream_index != stream_index) {
        av_packet_unref(packet);
        continue;
      }
      ++packets_read;
      if (demux_next >= 0) ++demux_next;
      const bool corrupt = (packet->flags & AV_PKT_FLAG_CORRUPT) || !PacketSound(packet);
      rc = corrupt ? AVERROR_INVALIDDATA : avcodec_send_packet(codec, packet);
      av_packet_unref(packet);
      if (rc < 0) {
        // Frames decoded before the damage stay readable; the rest of the file is ignored.
        demux_done = true;
        avcodec_send_packet(codec, nullptr);
      }
    }
    return false;
  }
};

VideoReader::VideoReader(const fs::path& path, int raw_width, int raw_height, int raw_channels, int decode_threads)
    : impl_(std::make_unique<Impl>()) {
  impl_->path = path;
  if (decode_threads < 0 || decode_threads > 64)
    ThrowInput("{}: decode_threads {} must be within 0..64 (0: one per core)", path.string(), decode_threads);
  impl_->decode_threads = decode_threads;
  if (!fs::exists(path)) ThrowInput("{}: no such video file", path.string());
  if (path.extension() == ".raw") {
    if (raw_width <= 0 || raw_height <= 0 || (raw_channels != 1 && raw_channels != 3))
      ThrowInput("{}: a raw video needs its frame size and channels (got {}x{}x{})", path.string(), raw_width,
                 raw_height, raw_channels);
    impl_->width = raw_width;
    impl_->height = raw_height;
    impl_->channels = raw_channels;
    impl_->raw_frame_bytes = static_cast<int64_t>(raw_width) * raw_height * raw_channels;
    impl_->raw.open(path, std::ios::binary);
    if (!impl_->raw) ThrowInput("{}: cannot open: {}", path.string(), std::strerror(errno));
  } else {
    impl_->OpenLibav();
  }
}

VideoReader::~VideoReader() = default;

bool VideoReader::Read(cv::Mat* frame) {
  if (impl_->format) return impl_->ReadLibav(frame);
  cv::Mat image(impl_->height, impl_->width, impl_->channels == 1 ? CV_8UC1 : CV_8UC3);
  const std::streamsize bytes = static_cast<std::streamsize>(image.total() * image.elemSize());
  impl_->raw.read(reinterpret_cast<char*>(image.data), bytes);
  if (impl_->raw.gcount() != bytes) return false;  // end, or a partial last frame after a crash
  *frame = image;
  ++impl_->frames_decoded;
  ++impl_->next_read;
  return true;
}

bool VideoReader::ReadAt(int64_t position, cv::Mat* frame) {
  if (impl_->format) return impl_->ReadLibavAt(position, frame);
  if (position < 0 || position >= frame_count()) return false;
  impl_->raw.clear();
  impl_->raw.seekg(position * impl_->raw_frame_bytes);
  impl_->next_read = position;
  return Read(frame);
}

int64_t VideoReader::packets_read() const { return impl_->packets_read; }
int64_t VideoReader::frames_decoded() const { return impl_->frames_decoded; }

int64_t VideoReader::frame_count() {
  if (impl_->format) {
    impl_->BuildIndex();
    return static_cast<int64_t>(impl_->index_ts.size());
  }
  std::error_code ec;
  const auto size = fs::file_size(impl_->path, ec);
  return ec ? 0 : static_cast<int64_t>(size) / impl_->raw_frame_bytes;
}

int VideoReader::width() const { return impl_->width; }
int VideoReader::height() const { return impl_->height; }
int VideoReader::channels() const { return impl_->channels; }

int64_t CountVideoFrames(const fs::path& path, int raw_width, int raw_height, int raw_channels) {
  if (path.extension() == ".raw") {
    if (!fs::exists(path)) ThrowInput("{}: no such video file", path.string());
    const int64_t frame_bytes = static_cast<int64_t>(raw_width) * raw_height * raw_channels;
    if (frame_bytes <= 0) ThrowInput("{}: a raw video needs its frame size", path.string());
    return static_cast<int64_t>(fs::file_size(path)) / frame_bytes;
  }
  VideoReader reader(path, raw_width, raw_height, raw_channels);
  cv::Mat frame;
  int64_t n = 0;
  while (reader.Read(&frame)) ++n;
  return n;
}

}  // namespace handrig
